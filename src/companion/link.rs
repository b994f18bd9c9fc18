//! The autopilot link's transports: UDP in/out, TCP in/out (BlueOS router endpoints, SITL) and
//! serial. A transport only moves bytes; framing is the intake's job, so that every received
//! byte can be recorded as it came. A lost link is reopened with a growing back-off (0.5 s to
//! 5 s), never in a spin.

use super::runtime::{Clock, Input};
use crate::record::Stream;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::Duration;
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen for datagrams; answer whoever sent the last one.
    UdpIn(String),
    /// Send datagrams to this address (and read the answers).
    UdpOut(String),
    TcpIn(String),
    TcpOut(String),
    Serial {
        device: String,
        baud: u32,
    },
}

#[derive(Debug, Error)]
pub enum LinkError {
    #[error("{endpoint}: {source}")]
    Io { endpoint: String, source: std::io::Error },
    #[error("{endpoint}: {message}")]
    Serial { endpoint: String, message: String },
}

impl Endpoint {
    /// `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT`,
    /// `serial:DEVICE:BAUD`.
    pub fn parse(c: &str) -> Result<Self, String> {
        let (scheme, rest) = c
            .split_once(':')
            .ok_or_else(|| format!("{c:?} has no scheme (udpin:, udpout:, tcpin:, tcpout:, serial:)"))?;
        match scheme {
            "udpin" | "udpout" | "tcpin" | "tcpout" => {
                let (host, port) = rest.rsplit_once(':').ok_or_else(|| format!("{c:?} needs HOST:PORT"))?;
                if host.is_empty() {
                    return Err(format!("{c:?} has no host"));
                }
                port.parse::<u16>().map_err(|_| format!("{c:?}: port {port:?} is not 0..=65535"))?;
                let a = rest.to_string();
                Ok(match scheme {
                    "udpin" => Endpoint::UdpIn(a),
                    "udpout" => Endpoint::UdpOut(a),
                    "tcpin" => Endpoint::TcpIn(a),
                    _ => Endpoint::TcpOut(a),
                })
            }
            "serial" => {
                let (device, baud) = rest.rsplit_once(':').ok_or_else(|| format!("{c:?} needs DEVICE:BAUD"))?;
                if device.is_empty() {
                    return Err(format!("{c:?} has no device"));
                }
                match baud.parse::<u32>() {
                    Ok(baud) if (1200..=4_000_000).contains(&baud) => {
                        Ok(Endpoint::Serial { device: device.into(), baud })
                    }
                    _ => Err(format!("{c:?}: baud {baud:?} is not a rate between 1200 and 4000000")),
                }
            }
            other => Err(format!("{c:?}: unknown scheme {other:?} (udpin, udpout, tcpin, tcpout, serial)")),
        }
    }

    fn name(&self) -> String {
        match self {
            Endpoint::UdpIn(a) => format!("udpin:{a}"),
            Endpoint::UdpOut(a) => format!("udpout:{a}"),
            Endpoint::TcpIn(a) => format!("tcpin:{a}"),
            Endpoint::TcpOut(a) => format!("tcpout:{a}"),
            Endpoint::Serial { device, baud } => format!("serial:{device}:{baud}"),
        }
    }
}

/// Grows 0.5 s, 1 s, 2 s, 4 s, 5 s, 5 s ... and starts again after a good session.
pub(crate) struct Backoff(u32);

impl Backoff {
    pub(crate) fn new() -> Self {
        Self(0)
    }
    pub(crate) fn reset(&mut self) {
        self.0 = 0;
    }
    pub(crate) fn next(&mut self) -> Duration {
        let d = Duration::from_millis(500u64 << self.0.min(4)).min(Duration::from_secs(5));
        self.0 += 1;
        d
    }
}

/// A UDP link that hears nothing for this long is reported silent (it has no connection to lose).
const UDP_SILENCE: Duration = Duration::from_secs(5);

/// Runs the autopilot link until `shutdown`: received bytes go to the core as records, bytes
/// from the core go out. Errors are logged and the link reopened.
pub async fn run_autopilot_link(
    endpoint: Endpoint,
    clock: Clock,
    to_core: mpsc::Sender<Input>,
    mut from_core: mpsc::Receiver<Vec<u8>>,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut backoff = Backoff::new();
    while !*shutdown.borrow() {
        let started = clock.now_ns();
        let result = tokio::select! {
            r = session(&endpoint, &clock, &to_core, &mut from_core) => r,
            _ = shutdown.changed() => return,
        };
        match result {
            Ok(()) => tracing::warn!(link = %endpoint.name(), "autopilot link closed by the peer"),
            Err(e) => tracing::warn!("autopilot link: {e}"),
        }
        // Drop what queued up while the link was down: stale estimates must not go out late.
        while from_core.try_recv().is_ok() {}
        if clock.now_ns().saturating_sub(started) > 10_000_000_000 {
            backoff.reset();
        }
        let wait = backoff.next();
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = shutdown.changed() => return,
        }
    }
}

/// Bytes from the autopilot that arrived at `t_ns`, to the core.
async fn record(to_core: &mpsc::Sender<Input>, t_ns: u64, bytes: Vec<u8>) {
    // The core may be slow for a moment (a keyframe): wait rather than lose bytes.
    let _ = to_core.send(Input::Record { stream: Stream::Mavlink, t_ns, bytes }).await;
}

async fn session(
    endpoint: &Endpoint,
    clock: &Clock,
    to_core: &mpsc::Sender<Input>,
    from_core: &mut mpsc::Receiver<Vec<u8>>,
) -> Result<(), LinkError> {
    let name = endpoint.name();
    let io = |source| LinkError::Io { endpoint: name.clone(), source };
    let mut buf = vec![0u8; 4096];
    match endpoint {
        Endpoint::UdpIn(addr) | Endpoint::UdpOut(addr) => {
            let out = matches!(endpoint, Endpoint::UdpOut(_));
            let socket = UdpSocket::bind(if out { "0.0.0.0:0" } else { addr.as_str() }).await.map_err(io)?;
            let mut peer: Option<SocketAddr> = None;
            if out {
                peer =
                    Some(
                        tokio::net::lookup_host(addr.as_str()).await.map_err(io)?.next().ok_or_else(|| {
                            io(std::io::Error::new(std::io::ErrorKind::NotFound, "host has no address"))
                        })?,
                    );
            }
            tracing::info!(link = %name, local = ?socket.local_addr().ok(), "autopilot link open");
            let mut silent = false;
            loop {
                tokio::select! {
                    r = tokio::time::timeout(UDP_SILENCE, socket.recv_from(&mut buf)) => match r {
                        Ok(Ok((n, from))) => {
                            if !out {
                                peer = Some(from);
                            }
                            if silent {
                                silent = false;
                                tracing::info!(link = %name, "autopilot link hears again");
                            }
                            record(to_core, clock.now_ns(), buf[..n].to_vec()).await;
                        }
                        // A port-unreachable answer to our send: the peer is not up yet.
                        Ok(Err(e)) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                        Ok(Err(e)) => return Err(io(e)),
                        Err(_) => {
                            if !silent {
                                silent = true;
                                tracing::warn!(link = %name, "autopilot link silent for {} s", UDP_SILENCE.as_secs());
                            }
                        }
                    },
                    Some(bytes) = from_core.recv() => {
                        if let Some(p) = peer
                            && let Err(e) = socket.send_to(&bytes, p).await
                            && e.kind() != std::io::ErrorKind::ConnectionRefused
                        {
                            return Err(io(e));
                        }
                    }
                }
            }
        }
        Endpoint::TcpIn(addr) => {
            let listener = TcpListener::bind(addr.as_str()).await.map_err(io)?;
            tracing::info!(link = %name, local = ?listener.local_addr().ok(), "waiting for the autopilot");
            let stream = listener.accept().await.map_err(io)?.0;
            tcp_session(stream, &name, clock, to_core, from_core).await.map_err(io)
        }
        Endpoint::TcpOut(addr) => {
            let stream = tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(addr.as_str()))
                .await
                .map_err(|_| io(std::io::Error::new(std::io::ErrorKind::TimedOut, "connect timed out")))?
                .map_err(io)?;
            tcp_session(stream, &name, clock, to_core, from_core).await.map_err(io)
        }
        Endpoint::Serial { device, baud } => {
            let serial = |e: serialport::Error| LinkError::Serial { endpoint: name.clone(), message: e.to_string() };
            let mut port =
                serialport::new(device.as_str(), *baud).timeout(Duration::from_millis(100)).open().map_err(serial)?;
            let mut reader = port.try_clone().map_err(serial)?;
            tracing::info!(link = %name, "autopilot link open");
            // serialport is blocking: a thread reads (and times what it read, so that the
            // task's scheduling does not move arrivals), the task writes.
            let (tx, mut rx) = mpsc::channel::<std::io::Result<(u64, Vec<u8>)>>(64);
            let reader_clock = clock.clone();
            std::thread::spawn(move || {
                let mut buf = vec![0u8; 1024];
                loop {
                    let r = match reader.read(&mut buf) {
                        Ok(0) => continue,
                        Ok(n) => Ok((reader_clock.now_ns(), buf[..n].to_vec())),
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                        Err(e) => Err(e),
                    };
                    let failed = r.is_err();
                    if tx.blocking_send(r).is_err() || failed {
                        return;
                    }
                }
            });
            loop {
                tokio::select! {
                    r = rx.recv() => match r {
                        Some(Ok((t_ns, bytes))) => record(to_core, t_ns, bytes).await,
                        Some(Err(e)) => return Err(io(e)),
                        None => return Ok(()),
                    },
                    Some(bytes) = from_core.recv() => port.write_all(&bytes).map_err(io)?,
                }
            }
        }
    }
}

async fn tcp_session(
    stream: TcpStream,
    name: &str,
    clock: &Clock,
    to_core: &mpsc::Sender<Input>,
    from_core: &mut mpsc::Receiver<Vec<u8>>,
) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    tracing::info!(link = %name, peer = ?stream.peer_addr().ok(), "autopilot link open");
    let (mut rd, mut wr) = stream.into_split();
    let mut buf = vec![0u8; 4096];
    loop {
        tokio::select! {
            r = rd.read(&mut buf) => match r? {
                0 => return Ok(()),
                n => record(to_core, clock.now_ns(), buf[..n].to_vec()).await,
            },
            Some(bytes) = from_core.recv() => wr.write_all(&bytes).await?,
        }
    }
}
