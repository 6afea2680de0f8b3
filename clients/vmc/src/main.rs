//! `flextrack-vmc`: parses flags and hands over to the library.

use clap::Parser;
use flextrack_vmc::{VmcConfig, run};
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

/// Stream the flextrack skeleton to a game engine as VMC protocol (OSC over UDP): VSeeFace,
/// Warudo, Unity (EVMC4U), Unreal (VMC4UE), Blender (VMC4B).
#[derive(Parser)]
#[command(version)]
struct Cli {
    /// Where the VMC receiver (Marionette) listens.
    #[arg(long, default_value = "127.0.0.1:39539")]
    target: SocketAddr,
    /// Bundles per second (at most 200).
    #[arg(long, default_value_t = 60.0)]
    rate: f64,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
    #[arg(long)]
    topics: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let Some(stop) = flextrack_ipc::stop_on_signals_or_report("flextrack-vmc") else {
        return ExitCode::FAILURE;
    };
    if !(cli.rate > 0.0 && cli.rate.is_finite()) {
        eprintln!(
            "flextrack-vmc: error: --rate {}: must be a positive number of Hz",
            cli.rate
        );
        return ExitCode::FAILURE;
    }
    let cfg = VmcConfig {
        topics: flextrack_ipc::topics_or_default(cli.topics.as_deref()),
        target: cli.target,
        rate_hz: cli.rate,
        duration: cli.duration.map(|d| Duration::from_secs_f64(d.max(0.0))),
    };
    eprintln!(
        "flextrack-vmc: sending VMC to {} at {} Hz",
        cfg.target,
        cfg.rate_hz.min(flextrack_vmc::MAX_RATE_HZ)
    );
    match run(&cfg, &stop) {
        Ok(n) => {
            eprintln!("flextrack-vmc: {n} bundles sent");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("flextrack-vmc: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
