//! `flextrack-bridge`: parses flags and hands over to the library.

use clap::{Parser, Subcommand};
use flextrack_app::{StopFlag, TopicsArg, parse_duration};
use flextrack_bridge::{
    BridgeError, ExportConfig, ImportConfig, LinkSecurity, Topic, export, import,
};
use std::process::ExitCode;
use std::time::Duration;

/// Carry flextrack's topics from the capture host to other hosts over Zenoh (TCP).
///
/// On the capture host: `flextrack-bridge export --listen tcp/0.0.0.0:7447` (or the address of
/// the interface the other hosts reach). On another host: `flextrack-bridge import --connect
/// tcp/CAPTURE-HOST:7447`; then run flextrack-record, -vmc, -view, -retarget, -calib or Python
/// clients there as usual. Keys are `flextrack/<prefix>/<topic>`, payloads the same
/// little-endian repr(C) bytes as in iceoryx2 (docs/topics.md, "Zenoh").
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Publish this host's topics on Zenoh and answer calibration and node-control requests.
    Export {
        /// Zenoh endpoint to listen on, tcp/ADDR:PORT (repeat for several).
        #[arg(long, required = true, value_name = "tcp/ADDR:PORT")]
        listen: Vec<String>,
        /// Also connect to this Zenoh peer or router (repeat for several).
        #[arg(long, value_name = "tcp/ADDR:PORT")]
        connect: Vec<String>,
        /// How long a forwarded request waits for the local service.
        #[arg(long, default_value = "10s", value_parser = parse_duration)]
        request_timeout: Duration,
        /// A progress line every this long.
        #[arg(long, default_value = "10s", value_parser = parse_duration)]
        report_every: Duration,
        #[command(flatten)]
        security: SecurityArgs,
        #[command(flatten)]
        topics: TopicsArg,
    },
    /// Republish an exporter's topics into this host's iceoryx2.
    Import {
        /// The exporter's endpoint, tcp/ADDR:PORT (repeat for several).
        #[arg(long, required = true, value_name = "tcp/ADDR:PORT")]
        connect: Vec<String>,
        /// The exporter's topic prefix (its --topics).
        #[arg(long, default_value = "flextrack", value_name = "PREFIX")]
        remote_topics: String,
        /// How long a forwarded request waits for the capture host.
        #[arg(long, default_value = "10s", value_parser = parse_duration)]
        request_timeout: Duration,
        /// A progress line every this long.
        #[arg(long, default_value = "10s", value_parser = parse_duration)]
        report_every: Duration,
        #[command(flatten)]
        security: SecurityArgs,
        /// Prefix to publish under on this host.
        #[command(flatten)]
        topics: TopicsArg,
    },
}

/// How the Zenoh link is protected (docs/security.md).
#[derive(clap::Args, Debug)]
struct SecurityArgs {
    /// A file of user:password lines (mode 600), the same on both hosts: Zenoh's user/password
    /// authentication. Required when an endpoint is not on loopback, unless --insecure.
    #[arg(long, value_name = "FILE")]
    credentials: Option<std::path::PathBuf>,
    /// Carry the topics off loopback without authentication: anyone who reaches the port can
    /// read every topic and send calibrations and node commands.
    #[arg(long)]
    insecure: bool,
}

impl SecurityArgs {
    fn link(self) -> LinkSecurity {
        LinkSecurity {
            credentials: self.credentials,
            insecure: self.insecure,
        }
    }
}

fn main() -> ExitCode {
    // Zenoh logs every connection retry at warn: the bridge says what matters itself.
    flextrack_app::main_with_log("flextrack-bridge", "info,zenoh=error", bridge)
}

fn bridge(cli: Cli, stop: StopFlag) -> Result<(), BridgeError> {
    match cli.command {
        Command::Export {
            listen,
            connect,
            request_timeout,
            report_every,
            security,
            topics,
        } => {
            let s = export(
                &ExportConfig {
                    topics: topics.topics(),
                    listen,
                    connect,
                    request_timeout,
                    report_every,
                    security: security.link(),
                },
                &stop,
            )?;
            eprintln!(
                "flextrack-bridge: exported {} node-sample batches, {} skeleton frames; {} prompts and {} requests carried back",
                s.published[0], s.published[1], s.prompts_in, s.requests
            );
        }
        Command::Import {
            connect,
            remote_topics,
            request_timeout,
            report_every,
            security,
            topics,
        } => {
            let s = import(
                &ImportConfig {
                    connect,
                    remote_prefix: remote_topics.trim_end_matches('/').to_owned(),
                    topics: topics.topics(),
                    request_timeout,
                    report_every,
                    security: security.link(),
                },
                &stop,
            )?;
            let lost: Vec<String> = Topic::FORWARD
                .iter()
                .zip(s.lost)
                .filter(|(_, n)| *n > 0)
                .map(|(t, n)| format!("{n} on {}", t.suffix()))
                .collect();
            eprintln!(
                "flextrack-bridge: imported {} node-sample batches, {} skeleton frames; missing: {} node samples, {} skeleton frames{}; {} refused{}; {} sequence reset(s); {} exporter restart(s)",
                s.received[0],
                s.received[1],
                s.node_samples_lost,
                s.frames_lost,
                if lost.is_empty() {
                    String::new()
                } else {
                    format!(" (lost in transit: {})", lost.join(", "))
                },
                s.refused,
                if s.invalid.total() > 0 {
                    format!(" ({})", s.invalid.summary())
                } else {
                    String::new()
                },
                s.sequence_resets,
                s.exporter_restarts
            );
        }
    }
    Ok(())
}
