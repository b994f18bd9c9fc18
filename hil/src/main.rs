//! `oislam-hil`: emulated devices for testing `oislam run` without a vehicle.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use oislam::sim::{MissionConfig, resolve_trajectory, resolve_world};
use oislam_hil::oculus::{Endpoints, SonarEmulator};
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::AtomicBool;

#[derive(Parser)]
#[command(name = "oislam-hil", version, about = "Emulated devices driven by the oislam simulator")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// An emulated Oculus M750d: status on UDP, data on TCP, images at the simulated pose.
    Sonar {
        #[arg(long, default_value = "val-marina")]
        world: String,
        #[arg(long, default_value = "fly-through-lr")]
        trajectory: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Mission seconds per second of wall clock.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// TCP data port (the device's is 52100).
        #[arg(long, default_value = "127.0.0.1:52100")]
        tcp: SocketAddr,
        /// Where the status datagrams go (the device broadcasts to port 52102).
        #[arg(long, default_value = "127.0.0.1:52102")]
        status_to: SocketAddr,
    },
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sonar { world, trajectory, seed, speed, tcp, status_to } => {
            anyhow::ensure!(speed > 0.0 && speed <= 100.0, "--speed {speed} must be in (0, 100]");
            let world = resolve_world(&world)?;
            let trajectory = resolve_trajectory(&trajectory, &world, seed)?;
            let config = MissionConfig { seed, ..MissionConfig::default() };
            let endpoints = Endpoints {
                data: TcpListener::bind(tcp).with_context(|| format!("binding {tcp}"))?,
                status: UdpSocket::bind("0.0.0.0:0")?,
                status_to,
            };
            if status_to.ip().is_unspecified() || status_to.ip().to_string().ends_with(".255") {
                endpoints.status.set_broadcast(true)?;
            }
            eprintln!("emulated M750d: data on tcp {}, status to udp {status_to}", endpoints.data.local_addr()?);
            SonarEmulator::new(world, &trajectory, config, speed).serve(&endpoints, &AtomicBool::new(false))?;
            Ok(())
        }
    }
}
