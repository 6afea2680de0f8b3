//! `flextrack-record`: parses flags and hands over to the library.

use clap::Parser;
use flextrack_record::{RecordConfig, run};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Record what flextrack-service publishes: a BVH of the skeleton, CSV files, and a lossless
/// raw log of every node sample that `flextrack-service --replay` plays back.
#[derive(Parser)]
#[command(version)]
struct Cli {
    /// Lossless raw log of every node sample and the calibration in force.
    #[arg(long)]
    raw: Option<PathBuf>,
    /// The skeleton as BVH (Y up, centimetres, T-pose rest).
    #[arg(long)]
    bvh: Option<PathBuf>,
    /// BVH frames per second (default: every skeleton frame the service publishes, 1 kHz
    /// with its default --interval; 60 or 120 for animation tools).
    #[arg(long)]
    bvh_rate: Option<f64>,
    /// Node samples as CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Skeleton frames as CSV (one row per segment).
    #[arg(long)]
    csv_skeleton: Option<PathBuf>,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// No status line.
    #[arg(long)]
    quiet: bool,
    /// Prefix of the iceoryx2 service names (default: $FLEXTRACK_TOPICS or "flextrack").
    #[arg(long)]
    topics: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let Some(stop) = flextrack_ipc::stop_on_signals_or_report("flextrack-record") else {
        return ExitCode::FAILURE;
    };
    if let Some(d) = cli.duration
        && !(d > 0.0 && d.is_finite())
    {
        eprintln!("flextrack-record: error: --duration {d}: must be a positive number of seconds");
        return ExitCode::FAILURE;
    }
    if let Some(r) = cli.bvh_rate
        && !(r > 0.0 && r <= 10_000.0)
    {
        eprintln!("flextrack-record: error: --bvh-rate {r}: must be between 0 and 10000 Hz");
        return ExitCode::FAILURE;
    }
    let cfg = RecordConfig {
        topics: flextrack_ipc::topics_or_default(cli.topics.as_deref()),
        raw: cli.raw,
        bvh: cli.bvh,
        csv: cli.csv,
        csv_skeleton: cli.csv_skeleton,
        bvh_rate: cli.bvh_rate,
        duration: cli.duration.map(Duration::from_secs_f64),
        status: !cli.quiet,
    };
    match run(&cfg, &stop) {
        Ok(s) => {
            eprintln!(
                "flextrack-record: {:.1} s, {} node samples, {} skeleton frames ({} in the BVH), {} samples and {} frames missing",
                s.seconds,
                s.samples,
                s.skeleton_frames,
                s.bvh_frames,
                s.sequence_gaps,
                s.frame_gaps
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("flextrack-record: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
