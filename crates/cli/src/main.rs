//! `sarmap`: the base-station command line.
//!
//! Each subcommand lives in its own module with its own clap `Args`, so the binary stays a thin
//! dispatcher over the library crates.

mod altitude;
mod altitude_formats;
mod eval;
mod export;
mod record;
mod replay;
mod ros2_bridge;
mod serve;
mod sim;
mod token;

use clap::{Parser, Subcommand};

/// sarmap base station: fuses what search-and-rescue robots see into one shared victim map.
#[derive(Parser)]
#[command(name = "sarmap", version, about)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `info,sarmap_server=debug`.
    #[arg(long, global = true, env = "SARMAP_LOG", default_value = "info")]
    log: String,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the base-station server (embedded demo mission when no config is given).
    Serve(serve::Args),
    /// Publish a simulated scenario over Zenoh, like real agents would.
    Sim(sim::Args),
    /// Record what is on Zenoh into an MCAP file.
    Record(record::Args),
    /// Replay an MCAP recording onto Zenoh at any speed.
    Replay(replay::Args),
    /// Evaluate accuracy: a scenario, `cyberzoo`, `keypoints`, `terrain` or `altitude`.
    Eval(eval::Args),
    /// Export the map of a mission record (GeoJSON, KML, CSV, CoT).
    Export(export::Args),
    /// Estimate drone altitude from detection frames of objects of known size.
    Altitude(altitude::Args),
    /// Bridge a ROS 2 robot (rmw_zenoh, CDR) into a mission and the victims back into ROS.
    Ros2Bridge(ros2_bridge::Args),
    /// Make a crew access token (viewer or operator) and its `[[auth.tokens]]` config entry.
    Token(token::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let mut filter = tracing_subscriber::EnvFilter::try_new(&cli.log)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    if let Ok(cap) = sarmap_bus::CONFIG_LOG_CAP.parse() {
        filter = filter.add_directive(cap);
    }
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    let result = match cli.cmd {
        Cmd::Serve(a) => serve::run(a),
        Cmd::Sim(a) => sim::run(a),
        Cmd::Record(a) => record::run(a),
        Cmd::Replay(a) => replay::run(a),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Export(a) => export::run(a),
        Cmd::Altitude(a) => altitude::run(a),
        Cmd::Token(a) => token::run(a),
        Cmd::Ros2Bridge(a) => ros2_bridge::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
