//! `flextrack-dump`: parses flags and hands over to the library.

use clap::Parser;
use flextrack_dump::{DumpConfig, Format, Topic, run};
use std::process::ExitCode;
use std::time::Duration;

/// Print what the flextrack service publishes: node samples, skeleton frames, statistics or
/// inquiry-table events, as CSV (header first) or JSON lines.
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    /// What to print.
    #[arg(value_enum)]
    topic: Topic,
    #[arg(long, value_enum, default_value_t = Format::Csv)]
    format: Format,
    /// Stop after this many samples (node samples, skeleton frames, statistics periods, events).
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
    #[arg(long)]
    topics: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let Some(stop) = flextrack_ipc::stop_on_signals_or_report("flextrack-dump") else {
        return ExitCode::FAILURE;
    };
    let cfg = DumpConfig {
        topics: flextrack_ipc::topics_or_default(cli.topics.as_deref()),
        topic: cli.topic,
        format: cli.format,
        count: cli.count,
        duration: cli.duration.map(|d| Duration::from_secs_f64(d.max(0.0))),
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match run(&cfg, &stop, &mut out) {
        Ok(s) => {
            if s.sequence_gaps > 0 {
                eprintln!(
                    "flextrack-dump: {} samples, {} missing (sequence gaps)",
                    s.samples, s.sequence_gaps
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("flextrack-dump: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
