//! `flextrack-app`: the shell every flextrack binary runs in, so that each `main` is only its
//! flags and a call into its library.
//!
//! - [`main_with`]: parse the flags (clap), install logging and the SIGINT/SIGTERM flag, run,
//!   and turn an error into one line `program: error: …` and exit status 1.
//! - [`TopicsArg`]: the `--topics PREFIX` flag of every program (default `$FLEXTRACK_TOPICS`,
//!   else `flextrack`).
//! - [`unix_ns`]: wall-clock time stamps. [`write_atomic`]: files a reader never sees half of.
//! - [`List`]: comma-separated flag values (`--segments Pelvis,Head`).
//! - [`read_input`], [`read_input_to_string`]: the one way a program reads a file named on its
//!   command line: regular files only, never more than a limit ([`limits`]).

use flextrack_shared::body::Segment;
use flextrack_shared::payload::Topics;
use flextrack_shared::wire::FrameType;
use std::error::Error;
use std::io::{Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

/// Set when the process is asked to stop (SIGINT, SIGTERM); every wait checks it.
pub type StopFlag = Arc<AtomicBool>;

/// Why the shell could not start a program.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("installing the Ctrl-C handler: {0}")]
    Signals(#[from] ctrlc::Error),
}

/// A flag set on SIGINT or SIGTERM (the handler is installed once per process).
pub fn stop_on_signals() -> Result<StopFlag, AppError> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))?;
    Ok(stop)
}

/// Logging to stderr at `default_level` unless `RUST_LOG` says otherwise.
pub fn init_tracing(default_level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| default_level.into());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// The whole `main` of a flextrack program: parses `C` from the command line (clap exits 2
/// on bad flags), installs logging (info) and the stop flag, calls `run`, and reports an error
/// as one line `program: error: cause: cause…` with exit status 1.
pub fn main_with<C, E>(program: &str, run: impl FnOnce(C, StopFlag) -> Result<(), E>) -> ExitCode
where
    C: clap::Parser,
    E: Into<Box<dyn Error + Send + Sync + 'static>>,
{
    main_with_log(program, "info", run)
}

/// As [`main_with`], with another default log filter (`RUST_LOG` still wins), e.g.
/// `info,zenoh=error` for a program whose libraries log every retry.
pub fn main_with_log<C, E>(
    program: &str,
    default_filter: &str,
    run: impl FnOnce(C, StopFlag) -> Result<(), E>,
) -> ExitCode
where
    C: clap::Parser,
    E: Into<Box<dyn Error + Send + Sync + 'static>>,
{
    let cli = C::parse();
    init_tracing(default_filter);
    let stop = match stop_on_signals() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{program}: error: {e}");
            return ExitCode::FAILURE;
        }
    };
    match run(cli, stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let e: Box<dyn Error + Send + Sync> = e.into();
            eprintln!("{program}: error: {}", error_chain(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}

/// An error and its causes, `outer: inner: innermost`, each said once.
pub fn error_chain(e: &(dyn Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut cur = e.source();
    while let Some(s) = cur {
        let text = s.to_string();
        if !out.ends_with(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cur = s.source();
    }
    out
}

/// The `--topics PREFIX` flag of every program.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TopicsArg {
    /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
    #[arg(long = "topics", value_name = "PREFIX")]
    pub prefix: Option<String>,
}

impl TopicsArg {
    pub fn topics(&self) -> Topics {
        topics_or_default(self.prefix.as_deref())
    }
}

/// The topics `prefix` names, else [`default_topics`].
pub fn topics_or_default(prefix: Option<&str>) -> Topics {
    prefix.map(Topics::new).unwrap_or_else(default_topics)
}

/// `flextrack` unless `FLEXTRACK_TOPICS` says otherwise.
pub fn default_topics() -> Topics {
    std::env::var("FLEXTRACK_TOPICS")
        .ok()
        .filter(|s| !s.is_empty())
        .map(|s| Topics::new(&s))
        .unwrap_or_default()
}

/// Nanoseconds since the Unix epoch (0 if the clock is before it).
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Writes `bytes` to `path` so that a reader (or a crash) never leaves half a file: a temporary
/// file beside it, written and fsynced, renamed over `path`, the folder fsynced.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] with the content written by `fill` (large files streamed in pieces).
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp~");
    let tmp = path.with_file_name(name);
    let result = (|| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        fill(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    // The rename is durable once the folder is.
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Ok(d) = std::fs::File::open(dir.unwrap_or(Path::new("."))) {
        let _ = d.sync_all();
    }
    Ok(())
}

pub mod realtime;

/// Size limits of the files programs read ([`read_input`]).
pub mod limits {
    /// A calibration file (a few kilobytes in practice).
    pub const CALIBRATION: u64 = 1 << 20;
    /// A calibration model (`models/*.json`, a few kilobytes).
    pub const MODEL: u64 = 1 << 20;
    /// A BVH clip or rig (an hour at 120 Hz of a 60-joint rig is about 150 MB).
    pub const BVH: u64 = 256 << 20;
    /// A mapping or other small text file.
    pub const SMALL_TEXT: u64 = 1 << 20;
}

/// Why a file named on the command line could not be read.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{}: {source}", path.display())]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: is {kind}, not a regular file", path.display())]
    NotAFile { path: PathBuf, kind: &'static str },
    #[error("{}: {size} bytes, more than the limit of {max} bytes", path.display())]
    TooLarge { path: PathBuf, size: u64, max: u64 },
    #[error("{}: more than the limit of {max} bytes (the file grew while being read)", path.display())]
    Grew { path: PathBuf, max: u64 },
    #[error("{}: reading: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not UTF-8 text (byte {at})", path.display())]
    NotUtf8 { path: PathBuf, at: usize },
}

impl InputError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            InputError::Open { path, .. }
            | InputError::NotAFile { path, .. }
            | InputError::TooLarge { path, .. }
            | InputError::Grew { path, .. }
            | InputError::Read { path, .. }
            | InputError::NotUtf8 { path, .. } => path,
        }
    }
}

/// What a file that is not a regular file is, for a message.
fn file_kind(t: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt as _;
        if t.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "not a regular file"
    }
}

/// Opens `path` for reading without blocking on a FIFO or device (`O_NONBLOCK`; regular files
/// ignore it), then checks what the opened file is (`fstat`), so the check and the read are
/// about the same file.
fn open_regular(path: &Path) -> Result<(std::fs::File, u64), InputError> {
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.custom_flags(rustix::fs::OFlags::NONBLOCK.bits() as i32);
    }
    let open_error = |source| InputError::Open {
        path: path.to_owned(),
        source,
    };
    // A directory opens on Unix; elsewhere its open error would hide what it is.
    if let Ok(m) = std::fs::metadata(path)
        && !m.is_file()
    {
        return Err(InputError::NotAFile {
            path: path.to_owned(),
            kind: file_kind(m.file_type()),
        });
    }
    let file = options.open(path).map_err(open_error)?;
    let meta = file.metadata().map_err(open_error)?;
    if !meta.is_file() {
        return Err(InputError::NotAFile {
            path: path.to_owned(),
            kind: file_kind(meta.file_type()),
        });
    }
    Ok((file, meta.len()))
}

/// Reads the whole of the file named on a command line: refused unless it is a regular file
/// (a FIFO, `/dev/zero`, a directory are refused with what they are) and at most `max_bytes`
/// long (checked before reading, and again while reading in case it grows).
pub fn read_input(path: &Path, max_bytes: u64) -> Result<Vec<u8>, InputError> {
    let (file, len) = open_regular(path)?;
    if len > max_bytes {
        return Err(InputError::TooLarge {
            path: path.to_owned(),
            size: len,
            max: max_bytes,
        });
    }
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|source| InputError::Read {
            path: path.to_owned(),
            source,
        })?;
    if bytes.len() as u64 > max_bytes {
        return Err(InputError::Grew {
            path: path.to_owned(),
            max: max_bytes,
        });
    }
    Ok(bytes)
}

/// [`read_input`] of a text file: also refused unless UTF-8.
pub fn read_input_to_string(path: &Path, max_bytes: u64) -> Result<String, InputError> {
    String::from_utf8(read_input(path, max_bytes)?).map_err(|e| InputError::NotUtf8 {
        path: path.to_owned(),
        at: e.utf8_error().valid_up_to(),
    })
}

/// [`read_input`] as a stream, for files read a piece at a time (a raw log, replayed with
/// constant memory whatever its size): the file, checked to be a regular file of at most
/// `max_bytes`, and its length.
pub fn open_input(path: &Path, max_bytes: u64) -> Result<(std::fs::File, u64), InputError> {
    let (file, len) = open_regular(path)?;
    if len > max_bytes {
        return Err(InputError::TooLarge {
            path: path.to_owned(),
            size: len,
            max: max_bytes,
        });
    }
    Ok((file, len))
}

/// A duration flag: `1ms`, `500us`, `2s`, `1.5` (seconds); refused unless positive, finite
/// and at most a day. The one parser every program's duration flags use.
pub fn parse_duration(s: &str) -> Result<std::time::Duration, String> {
    parse_duration_within(s, std::time::Duration::from_secs(86_400))
}

/// [`parse_duration`] with another upper bound.
pub fn parse_duration_within(
    s: &str,
    max: std::time::Duration,
) -> Result<std::time::Duration, String> {
    let s = s.trim();
    let (num, unit) = s
        .find(|c: char| c.is_ascii_alphabetic() || c == 'µ')
        .map_or((s, "s"), |i| (&s[..i], &s[i..]));
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: expected a duration such as 1ms, 500us, 2s"))?;
    let secs = match unit {
        "s" => v,
        "ms" => v / 1e3,
        "us" | "µs" => v / 1e6,
        "min" => v * 60.0,
        _ => {
            return Err(format!(
                "{s:?}: unknown unit {unit:?} (use s, ms, us or min)"
            ));
        }
    };
    if !(secs.is_finite() && secs > 0.0) {
        return Err(format!("{s:?}: must be a positive, finite duration"));
    }
    if secs > max.as_secs_f64() {
        return Err(format!("{s:?}: at most {:?}", max));
    }
    Ok(std::time::Duration::from_secs_f64(secs))
}

/// A comma-separated list as one flag value (clap would read a `Vec` as many values).
#[derive(Debug, Clone, PartialEq)]
pub struct List<T>(pub Vec<T>);

impl std::str::FromStr for List<Segment> {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_segments(s).map(List)
    }
}

impl std::str::FromStr for List<FrameType> {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_frames(s).map(List)
    }
}

/// `full` (or `all`), `upper`, `lower`, or segment names separated by commas.
pub fn parse_segments(s: &str) -> Result<Vec<Segment>, String> {
    match s {
        "full" | "all" => Ok(Segment::ALL.to_vec()),
        "upper" => Ok(Segment::UPPER.to_vec()),
        "lower" => Ok(Segment::LOWER.to_vec()),
        list => list
            .split(',')
            .map(|n| n.trim().parse::<Segment>().map_err(|e| e.to_string()))
            .collect(),
    }
}

/// `acc,gyro,angle,quat`: the streamed frame types by their short names.
pub fn parse_frames(s: &str) -> Result<Vec<FrameType>, String> {
    s.split(',')
        .map(|n| {
            let t = FrameType::from_short_name(n.trim()).ok_or_else(|| {
                format!("unknown frame {n:?}: use time, acc, gyro, angle, mag, quat, ...")
            })?;
            if t == FrameType::RegisterRead {
                return Err("the register-read reply is not a streamed frame".into());
            }
            Ok(t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_whole_files_and_leave_no_temporary() {
        let dir = std::env::temp_dir().join(format!("flextrack-app-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(names.len(), 1);
        // A failing writer leaves the old file.
        let r = write_atomic_with(&p, |_| Err(std::io::Error::other("boom")));
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn inputs_are_regular_files_within_a_limit() {
        let dir = std::env::temp_dir().join(format!("flextrack-app-in-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("cal.json");
        std::fs::write(&p, b"{\"a\": 1}").unwrap();
        assert_eq!(read_input(&p, 100).unwrap(), b"{\"a\": 1}");
        assert_eq!(read_input_to_string(&p, 8).unwrap(), "{\"a\": 1}");
        let e = read_input(&p, 7).unwrap_err();
        assert!(
            matches!(
                e,
                InputError::TooLarge {
                    size: 8,
                    max: 7,
                    ..
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string()
                .contains("cal.json: 8 bytes, more than the limit of 7"),
            "{e}"
        );
        std::fs::write(&p, [0x66, 0xFF, 0x66]).unwrap();
        assert!(matches!(
            read_input_to_string(&p, 100),
            Err(InputError::NotUtf8 { at: 1, .. })
        ));
        let e = read_input(&dir, 100).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("{}: is a directory, not a regular file", dir.display())
        );
        let e = read_input(&dir.join("missing"), 100).unwrap_err();
        assert!(matches!(e, InputError::Open { .. }), "{e}");
        assert!(e.to_string().contains("missing: "), "{e}");
        #[cfg(unix)]
        {
            let e = read_input(Path::new("/dev/zero"), 1 << 20).unwrap_err();
            assert_eq!(
                e.to_string(),
                "/dev/zero: is a character device, not a regular file"
            );
            // A FIFO with no writer: refused at once, not waited on.
            let fifo = dir.join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                let t = std::time::Instant::now();
                let e = read_input_to_string(&fifo, 1 << 20).unwrap_err();
                assert!(matches!(e, InputError::NotAFile { .. }), "{e}");
                assert!(
                    e.to_string()
                        .ends_with("fifo: is a FIFO (named pipe), not a regular file"),
                    "{e}"
                );
                assert!(t.elapsed() < std::time::Duration::from_secs(1));
            }
            // A symbolic link to a regular file is read.
            let link = dir.join("link");
            std::fs::write(&p, b"x").unwrap();
            std::os::unix::fs::symlink(&p, &link).unwrap();
            assert_eq!(read_input(&link, 1).unwrap(), b"x");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn durations_parse_or_are_refused() {
        use std::time::Duration;
        assert_eq!(parse_duration("1ms"), Ok(Duration::from_millis(1)));
        assert_eq!(parse_duration("500us"), Ok(Duration::from_micros(500)));
        assert_eq!(parse_duration("2"), Ok(Duration::from_secs(2)));
        assert_eq!(parse_duration("1.5min"), Ok(Duration::from_secs(90)));
        for bad in ["inf", "NaN", "-1s", "0", "1e300", "1 parsec", "", "1e-300s"] {
            assert!(parse_duration(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn lists_parse_or_say_what_is_wrong() {
        let l: List<Segment> = "Pelvis, Head".parse().unwrap();
        assert_eq!(l.0, [Segment::Pelvis, Segment::Head]);
        assert_eq!("full".parse::<List<Segment>>().unwrap().0.len(), 17);
        assert!("Pelvis,Tail".parse::<List<Segment>>().is_err());
        assert!("quat,nonsense".parse::<List<FrameType>>().is_err());
    }
}
