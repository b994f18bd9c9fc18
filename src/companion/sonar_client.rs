//! The Oculus M750d client: hears the status broadcasts (UDP 52102) to find the sonar and to
//! pass its health on, connects to the data port (TCP 52100), sends the configured SimpleFire
//! and re-sends it as the keep-alive the device expects, passes every received byte on, and
//! reconnects when the sonar falls silent or the connection drops.
#![warn(missing_docs)]

use super::config::SonarConfig;
use super::io::{Backoff, Input};
use crate::clock::MonotonicClock;
use crate::record::Stream;
use crate::sonar::M750D_DEVICE_ID;
use crate::sonar::protocol::{Layout, SimpleFire, StatusMessage};
use std::net::{Ipv4Addr, SocketAddr};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

/// The SimpleFire (v2) for `config`.
pub fn fire_message(config: &SonarConfig) -> Vec<u8> {
    SimpleFire::new(config.fire(), Layout::V2, M750D_DEVICE_ID).encode()
}

/// The sonar client task. It owns two sockets: the UDP status port, which a child task listens
/// on for the whole run (every datagram goes to the core as a record; a valid one also says
/// where the sonar is), and the TCP data connection, opened to the configured address or to
/// the one the broadcasts give. Everything received goes to the core unparsed; the fire message
/// goes out on connecting and again as the keep-alive. A connection that ends (closed, silent
/// past `silence_timeout_s`, an error) is reopened: at once after a silence, after the back-off
/// otherwise. Shutdown ends the task at its next await; the status listener is aborted with it.
pub async fn run_sonar_client(
    config: SonarConfig,
    clock: MonotonicClock,
    to_core: mpsc::Sender<Input>,
    mut shutdown: watch::Receiver<bool>,
) {
    let (found_tx, found_rx) = watch::channel::<Option<Ipv4Addr>>(None);
    let status = tokio::spawn(listen_status(config.status_port, clock.clone(), to_core.clone(), found_tx));
    let mut backoff = Backoff::new();
    while !*shutdown.borrow() {
        let result = tokio::select! {
            r = connection(&config, &clock, &to_core, found_rx.clone()) => r,
            _ = shutdown.changed() => break,
        };
        match &result {
            Ok(ConnectionEnd::Silent(s)) => tracing::warn!("sonar silent for {s:.1} s: reconnecting"),
            Ok(ConnectionEnd::Closed) => tracing::warn!("sonar closed the data connection: reconnecting"),
            Err(e) => tracing::warn!("sonar: {e}"),
        }
        let wait =
            if matches!(result, Ok(ConnectionEnd::Silent(_))) { Duration::from_millis(500) } else { backoff.next() };
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = shutdown.changed() => break,
        }
    }
    status.abort();
}

/// How a data connection ended without an error.
enum ConnectionEnd {
    /// Nothing arrived for this many seconds: the sonar stopped pinging or the link hangs.
    Silent(f64),
    /// The sonar closed the connection.
    Closed,
}

/// One data connection: the sonar's address (configured, or from the status broadcasts when
/// `address` is not an IP), the connect (2 s at most), the fire, then bytes to the core until
/// it ends. The keep-alive tick doubles as the silence check.
async fn connection(
    config: &SonarConfig,
    clock: &MonotonicClock,
    to_core: &mpsc::Sender<Input>,
    mut found: watch::Receiver<Option<Ipv4Addr>>,
) -> std::io::Result<ConnectionEnd> {
    let ip = match config.address.parse::<Ipv4Addr>() {
        Ok(ip) => ip,
        Err(_) => {
            tracing::info!("waiting for a sonar status broadcast on udp {}", config.status_port);
            loop {
                if let Some(ip) = *found.borrow_and_update() {
                    break ip;
                }
                if found.changed().await.is_err() {
                    return Err(std::io::Error::other("status listener stopped"));
                }
            }
        }
    };
    let addr = SocketAddr::from((ip, config.data_port));
    let mut stream = tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(addr))
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, format!("connecting to {addr} timed out")))??;
    stream.set_nodelay(true)?;
    let fire = fire_message(config);
    stream.write_all(&fire).await?;
    tracing::info!(%addr, "sonar connected, fire sent");
    let mut keepalive = tokio::time::interval(Duration::from_secs_f64(config.keepalive_s));
    let mut last_rx = clock.now_ns();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        tokio::select! {
            r = stream.read(&mut buf) => match r? {
                0 => return Ok(ConnectionEnd::Closed),
                n => {
                    last_rx = clock.now_ns();
                    let _ = to_core.send(Input::Record { stream: Stream::OculusTcp, t_ns: last_rx, bytes: buf[..n].to_vec() }).await;
                }
            },
            _ = keepalive.tick() => {
                let silent = clock.now_ns().saturating_sub(last_rx) as f64 * 1e-9;
                if silent > config.silence_timeout_s {
                    return Ok(ConnectionEnd::Silent(silent));
                }
                stream.write_all(&fire).await?;
            }
        }
    }
}

/// Every status datagram is passed on (recorded, and its health bits read by the core); valid
/// ones also say where the sonar is. A bad datagram is counted and listening goes on.
async fn listen_status(
    port: u16,
    clock: MonotonicClock,
    to_core: mpsc::Sender<Input>,
    found: watch::Sender<Option<Ipv4Addr>>,
) {
    let socket = loop {
        match UdpSocket::bind(("0.0.0.0", port)).await {
            Ok(s) => break s,
            Err(e) => {
                tracing::warn!("sonar status port udp {port}: {e}; trying again in 5 s");
                tokio::time::sleep(Duration::from_secs(5)).await;
            }
        }
    };
    let mut buf = vec![0u8; 2048];
    let mut invalid = 0u64;
    loop {
        let Ok((n, from)) = socket.recv_from(&mut buf).await else { continue };
        let bytes = &buf[..n];
        let _ = to_core
            .send(Input::Record { stream: Stream::OculusStatus, t_ns: clock.now_ns(), bytes: bytes.to_vec() })
            .await;
        match StatusMessage::decode(bytes) {
            Ok(s) => {
                let ip = Ipv4Addr::from(s.ip_addr);
                found.send_if_modified(|old| {
                    let changed = *old != Some(ip);
                    *old = Some(ip);
                    changed
                });
            }
            Err(e) => {
                invalid += 1;
                if invalid.is_power_of_two() {
                    tracing::warn!(%from, "{invalid} invalid sonar status datagrams, latest: {e}");
                }
            }
        }
    }
}
