//! `softgrasp`: the operator's front ends on one engine. With no subcommand it starts the TUI on the
//! embedded simulator; `run SCRIPT` drives the same engine headless.

mod app;
mod headless;
mod setup;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "softgrasp",
    version,
    about = "Teach a NAO humanoid's right arm to reach and grasp with a soft gripper"
)]
pub struct Cli {
    #[command(flatten)]
    pub devices: setup::DeviceArgs,
    #[command(subcommand)]
    pub command: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run a script of commands headless (one command a line; `#` comments; `-` reads stdin).
    Run {
        script: PathBuf,
        /// Print one JSON object per event on stdout.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let _log_guard = setup::init_logging();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("softgrasp: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        None => app::run(&cli.devices).map(|_| ExitCode::SUCCESS),
        Some(Cmd::Run { script, json }) => headless::run_script(&cli.devices, &script, json),
    }
}
