//! The autopilot link: one task that owns the connection to ArduSub, hands every received byte
//! to the core as a record (stamped on arrival, before any parsing, so that a recording holds
//! what came) and writes what the core sends back. Framing is the intake's job; a transport
//! only moves bytes. Each transport (UDP in/out for BlueOS router endpoints, TCP in/out for
//! SITL, serial for a Pixhawk on USB) is one function of the same shape over `LinkIo`. A lost
//! link is reopened with a growing back-off (0.5 s to 5 s), never in a spin; the task stops
//! when the shutdown signal turns.
#![warn(missing_docs)]

use super::io::{Backoff, Input};
use crate::clock::MonotonicClock;
use crate::record::Stream;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::Duration;
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

/// Where the autopilot is, parsed once from `autopilot.connection`: one variant per transport,
/// each with what it needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Listen for datagrams; answer whoever sent the last one.
    UdpIn(NetAddress),
    /// Send datagrams to this address (and read the answers).
    UdpOut(NetAddress),
    /// Listen for one TCP connection at a time (a ground station or SITL connecting in).
    TcpIn(NetAddress),
    /// Connect to this TCP address (ArduSub SITL's `tcp:5760`, mavlink-router).
    TcpOut(NetAddress),
    /// A serial port (the Pixhawk's USB or TELEM port).
    Serial(SerialDevice),
}

/// A host (name or address, as written) and a port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetAddress {
    /// Host name or address, as written in the configuration.
    pub host: String,
    /// Port number.
    pub port: u16,
}

impl std::fmt::Display for NetAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.host, self.port)
    }
}

/// A serial port and its baud rate (`serial:/dev/ttyACM0:115200`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialDevice {
    /// The device path.
    pub device: String,
    /// Baud rate.
    pub baud: u32,
}

/// Why a link session ended; the task logs it and opens the link again.
#[derive(Debug, Error)]
pub enum LinkError {
    /// A socket failed to bind, connect, read or write.
    #[error("{endpoint}: {source}")]
    Io {
        /// The endpoint as written.
        endpoint: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The serial port could not be opened or configured.
    #[error("{endpoint}: {message}")]
    Serial {
        /// The endpoint as written.
        endpoint: String,
        /// What the serial port library said.
        message: String,
    },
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
                let port = port.parse::<u16>().map_err(|_| format!("{c:?}: port {port:?} is not 0..=65535"))?;
                let a = NetAddress { host: host.to_string(), port };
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
                        Ok(Endpoint::Serial(SerialDevice { device: device.into(), baud }))
                    }
                    _ => Err(format!("{c:?}: baud {baud:?} is not a rate between 1200 and 4000000")),
                }
            }
            other => Err(format!("{c:?}: unknown scheme {other:?} (udpin, udpout, tcpin, tcpout, serial)")),
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::TcpIn(a) => write!(f, "tcpin:{a}"),
            Endpoint::TcpOut(a) => write!(f, "tcpout:{a}"),
            Endpoint::Serial(s) => write!(f, "serial:{}:{}", s.device, s.baud),
        }
    }
}

/// A UDP link that hears nothing for this long is reported silent (it has no connection to lose).
const UDP_SILENCE: Duration = Duration::from_secs(5);

/// What every session of the link works with: the clock that stamps arrivals, the bounded
/// channel of records to the core and the one of bytes from it.
struct LinkIo {
    clock: MonotonicClock,
    to_core: mpsc::Sender<Input>,
    from_core: mpsc::Receiver<Vec<u8>>,
}

impl LinkIo {
    /// Bytes from the autopilot that arrived at `t_ns`, to the core.
    async fn record(&self, t_ns: u64, bytes: Vec<u8>) {
        // The core may be slow for a moment (a keyframe): wait rather than lose bytes.
        let _ = self.to_core.send(Input::Record { stream: Stream::Mavlink, t_ns, bytes }).await;
    }
}

/// The link task: owns the endpoint and the channels, reopens the link until shutdown.
pub struct AutopilotLink {
    endpoint: Endpoint,
    io: LinkIo,
    shutdown: watch::Receiver<bool>,
}

impl AutopilotLink {
    /// A link to `endpoint` that stamps received bytes with `clock`, hands them to the core on
    /// `to_core`, writes what comes on `from_core`, and stops when `shutdown` turns true.
    pub fn new(
        endpoint: Endpoint,
        clock: MonotonicClock,
        to_core: mpsc::Sender<Input>,
        from_core: mpsc::Receiver<Vec<u8>>,
        shutdown: watch::Receiver<bool>,
    ) -> Self {
        Self { endpoint, io: LinkIo { clock, to_core, from_core }, shutdown }
    }

    /// Runs the link until shutdown. A session that ends (the peer closed, an error) is logged
    /// and reopened after the back-off, which starts again after a session of 10 s or more.
    pub async fn run(mut self) {
        let mut backoff = Backoff::new();
        while !*self.shutdown.borrow() {
            let started = self.io.clock.now_ns();
            let result = tokio::select! {
                r = session(&self.endpoint, &mut self.io) => r,
                _ = self.shutdown.changed() => return,
            };
            match result {
                Ok(()) => tracing::warn!(link = %self.endpoint, "autopilot link closed by the peer"),
                Err(e) => tracing::warn!("autopilot link: {e}"),
            }
            // Drop what queued up while the link was down: stale estimates must not go out late.
            while self.io.from_core.try_recv().is_ok() {}
            if self.io.clock.now_ns().saturating_sub(started) > 10_000_000_000 {
                backoff.reset();
            }
            let wait = backoff.next();
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = self.shutdown.changed() => return,
            }
        }
    }
}

/// One session on `endpoint`'s transport, until the peer closes it or it fails.
async fn session(endpoint: &Endpoint, io: &mut LinkIo) -> Result<(), LinkError> {
    let name = endpoint.to_string();
    let as_link_error = |source| LinkError::Io { endpoint: name.clone(), source };
    match endpoint {
        Endpoint::UdpIn(at) => udp_session(io, at, &name, UdpPeer::WhoeverSent).await.map_err(as_link_error),
        Endpoint::UdpOut(at) => udp_session(io, at, &name, UdpPeer::This).await.map_err(as_link_error),
        Endpoint::TcpIn(at) => tcp_in_session(io, at, &name).await.map_err(as_link_error),
        Endpoint::TcpOut(at) => tcp_out_session(io, at, &name).await.map_err(as_link_error),
        Endpoint::Serial(device) => serial_session(io, device, &name).await,
    }
}

/// Whom a UDP link sends to.
#[derive(Clone, Copy, PartialEq)]
enum UdpPeer {
    /// `udpin`: bound to the address; answers whoever sent the last datagram.
    WhoeverSent,
    /// `udpout`: an ephemeral port, sending to the address.
    This,
}

async fn udp_session(io: &mut LinkIo, at: &NetAddress, name: &str, to: UdpPeer) -> std::io::Result<()> {
    let address = at.to_string();
    let socket = UdpSocket::bind(if to == UdpPeer::This { "0.0.0.0:0" } else { address.as_str() }).await?;
    let mut peer: Option<SocketAddr> = None;
    if to == UdpPeer::This {
        peer = Some(
            tokio::net::lookup_host(address.as_str())
                .await?
                .next()
                .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::NotFound, "host has no address"))?,
        );
    }
    tracing::info!(link = %name, local = ?socket.local_addr().ok(), "autopilot link open");
    let mut buf = vec![0u8; 4096];
    let mut silent = false;
    loop {
        tokio::select! {
            r = tokio::time::timeout(UDP_SILENCE, socket.recv_from(&mut buf)) => match r {
                Ok(Ok((n, from))) => {
                    if to == UdpPeer::WhoeverSent {
                        peer = Some(from);
                    }
                    if silent {
                        silent = false;
                        tracing::info!(link = %name, "autopilot link hears again");
                    }
                    io.record(io.clock.now_ns(), buf[..n].to_vec()).await;
                }
                // A port-unreachable answer to our send: the peer is not up yet.
                Ok(Err(e)) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    if !silent {
                        silent = true;
                        tracing::warn!(link = %name, "autopilot link silent for {} s", UDP_SILENCE.as_secs());
                    }
                }
            },
            Some(bytes) = io.from_core.recv() => {
                if let Some(p) = peer
                    && let Err(e) = socket.send_to(&bytes, p).await
                    && e.kind() != std::io::ErrorKind::ConnectionRefused
                {
                    return Err(e);
                }
            }
        }
    }
}

async fn tcp_in_session(io: &mut LinkIo, at: &NetAddress, name: &str) -> std::io::Result<()> {
    let listener = TcpListener::bind(at.to_string()).await?;
    tracing::info!(link = %name, local = ?listener.local_addr().ok(), "waiting for the autopilot");
    let stream = listener.accept().await?.0;
    tcp_stream_session(io, stream, name).await
}

async fn tcp_out_session(io: &mut LinkIo, at: &NetAddress, name: &str) -> std::io::Result<()> {
    let stream = tokio::time::timeout(Duration::from_secs(2), TcpStream::connect(at.to_string()))
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "connect timed out"))??;
    tcp_stream_session(io, stream, name).await
}

/// A connected TCP stream, either way it was opened.
async fn tcp_stream_session(io: &mut LinkIo, stream: TcpStream, name: &str) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    tracing::info!(link = %name, peer = ?stream.peer_addr().ok(), "autopilot link open");
    let (mut rd, mut wr) = stream.into_split();
    let mut buf = vec![0u8; 4096];
    loop {
        tokio::select! {
            r = rd.read(&mut buf) => match r? {
                0 => return Ok(()),
                n => io.record(io.clock.now_ns(), buf[..n].to_vec()).await,
            },
            Some(bytes) = io.from_core.recv() => wr.write_all(&bytes).await?,
        }
    }
}

/// serialport is blocking: a thread reads (and stamps what it read, so that the task's
/// scheduling does not move arrivals) and another writes; the task only passes bytes between
/// them and the channels, so that a slow port never blocks the runtime.
async fn serial_session(io: &mut LinkIo, at: &SerialDevice, name: &str) -> Result<(), LinkError> {
    let serial_error = |e: serialport::Error| LinkError::Serial { endpoint: name.to_string(), message: e.to_string() };
    let mut reader = serialport::new(at.device.as_str(), at.baud)
        .timeout(Duration::from_millis(100))
        .open()
        .map_err(serial_error)?;
    let mut writer = reader.try_clone().map_err(serial_error)?;
    tracing::info!(link = %name, "autopilot link open");
    // Either thread's failure ends the session through the same channel.
    let (arrived, mut arrivals) = mpsc::channel::<std::io::Result<(u64, Vec<u8>)>>(64);
    let reader_clock = io.clock.clone();
    let read_failed = arrived.clone();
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
            if read_failed.blocking_send(r).is_err() || failed {
                return;
            }
        }
    });
    let (to_port, mut outgoing) = mpsc::channel::<Vec<u8>>(64);
    std::thread::spawn(move || {
        while let Some(bytes) = outgoing.blocking_recv() {
            if let Err(e) = writer.write_all(&bytes) {
                let _ = arrived.blocking_send(Err(e));
                return;
            }
        }
    });
    loop {
        tokio::select! {
            r = arrivals.recv() => match r {
                Some(Ok((t_ns, bytes))) => io.record(t_ns, bytes).await,
                Some(Err(source)) => return Err(LinkError::Io { endpoint: name.to_string(), source }),
                None => return Ok(()),
            },
            Some(bytes) = io.from_core.recv() => {
                // The writer is gone only after it failed, which `arrivals` then says.
                let _ = to_port.send(bytes).await;
            }
        }
    }
}
