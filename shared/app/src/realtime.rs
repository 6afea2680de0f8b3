//! Real-time scheduling for threads whose timing is their job (the service's query loop, the
//! emulator's nodes): on a busy machine an ordinary thread waits behind whatever else is
//! runnable (the demo on a loaded 2-core box stalled the loop for hundreds of milliseconds),
//! while a `SCHED_FIFO` thread runs as soon as its deadline comes. Such threads sleep between
//! their deadlines, so they take only what they use; the kernel's real-time throttling
//! (`sched_rt_runtime_us`, 95% by default) keeps the rest of the system alive even if not.

/// The query loop's priority: above ordinary threads, below the kernel's threaded interrupts
/// (50) and audio servers' usual 60-90.
pub const QUERY_LOOP_PRIORITY: i32 = 20;
/// The emulator's virtual nodes (hardware of their own in reality): below the query loop.
pub const EMULATED_NODE_PRIORITY: i32 = 10;

/// What became of the request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// The calling thread now runs `SCHED_FIFO` at the priority asked for.
    Granted,
    /// The system refused (no `CAP_SYS_NICE` and no `rtprio` limit, or a container without
    /// real-time time): the loop runs at normal priority.
    Refused(String),
}

/// Asks for `SCHED_FIFO` at `priority` (1..99) for the calling thread.
#[cfg(target_os = "linux")]
pub fn request(priority: i32) -> Outcome {
    let param = libc::sched_param {
        sched_priority: priority.clamp(1, 99),
    };
    // SAFETY: `sched_setscheduler` reads `param` (a valid, initialised struct that outlives
    // the call) and changes only the scheduling of the calling thread (pid 0); it touches no
    // memory of ours otherwise.
    #[allow(unsafe_code)]
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Outcome::Granted
    } else {
        Outcome::Refused(std::io::Error::last_os_error().to_string())
    }
}

/// Elsewhere: not asked for.
#[cfg(not(target_os = "linux"))]
pub fn request(_priority: i32) -> Outcome {
    Outcome::Refused("real-time scheduling is only asked for on Linux".into())
}
