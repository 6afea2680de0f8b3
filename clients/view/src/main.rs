//! `flextrack-view`: parses flags and hands over to the library.

use clap::Parser;
use flextrack_view::{ViewConfig, run};
use std::net::SocketAddr;
use std::process::ExitCode;

/// The live flextrack viewer: the skeleton animated at 30 Hz, the node table and the
/// calibration state, as a web page on this machine (no outside network).
#[derive(Parser)]
#[command(version)]
struct Cli {
    /// Address of the web page.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
    #[arg(long)]
    topics: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let Some(stop) = flextrack_ipc::stop_on_signals_or_report("flextrack-view") else {
        return ExitCode::FAILURE;
    };
    let cfg = ViewConfig {
        topics: flextrack_ipc::topics_or_default(cli.topics.as_deref()),
        listen: cli.listen,
    };
    match run(&cfg, stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("flextrack-view: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
