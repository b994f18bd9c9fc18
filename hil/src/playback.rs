//! Playback of a log through a serial port, as a Pixhawk on USB would send it: the MAVLink
//! bytes of a recording, a tlog or a raw capture go out at the recorded pace, the recording's
//! sonar bytes go out at the same time on an emulated Oculus data port (and its status
//! datagrams to the status port), and whatever the companion sends back is kept as a tlog.
//!
//! On a pseudo-terminal the companion's presence is seen as a modem sees carrier: while no
//! program holds the terminal's other end, the master side reports a hang-up. Playback waits
//! for the companion (and, when the sonar is served, for its data connection) before the first
//! record, so that nothing is played into a port nobody reads.

use oislam::autopilot::intake::MavlinkFramer;
use oislam::record::import::Imported;
use oislam::record::{RecordError, Stream};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PlaybackError {
    #[error("{0}")]
    Log(#[from] RecordError),
    #[error("serial port: {0}")]
    Serial(String),
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
}

/// Where the recording's sonar bytes are served: the data port the companion connects to and
/// the address its status datagrams go to.
pub struct SonarPlayback {
    pub data: TcpListener,
    pub status: UdpSocket,
    pub status_to: SocketAddr,
}

#[derive(Debug, Clone, Copy)]
pub struct PlaybackOptions {
    /// Recorded seconds per second of wall clock.
    pub speed: f64,
    /// Wait for the companion before the first record (a pseudo-terminal's other end opened,
    /// the sonar connected when served).
    pub wait_for_companion: bool,
    /// Keep listening to the companion this long after the last record.
    pub linger_s: f64,
}

/// What was played and what came back.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PlaybackReport {
    pub mavlink_records: u64,
    pub mavlink_bytes: u64,
    pub sonar_records: u64,
    pub sonar_bytes: u64,
    pub status_datagrams: u64,
    /// Records that could not go out: the companion was not there (hang-up, no sonar
    /// connection) or the port stalled for a second.
    pub dropped_records: u64,
    pub recorded_s: f64,
    pub wall_s: f64,
    /// Seconds waited for the companion before the first record.
    pub waited_s: f64,
    /// How late records went out against the recorded pace, seconds (largest).
    pub largest_lag_s: f64,
    pub sonar_connections: u64,
    /// What the companion sent on the serial port, by message name.
    pub companion_frames: u64,
    pub companion_skipped_bytes: u64,
    pub companion_messages: BTreeMap<String, u64>,
}

/// The serial port's reader: frames what the companion sends into the tlog and says whether a
/// pseudo-terminal's other end is open.
struct Listener {
    present: AtomicBool,
    bytes: AtomicU64,
    stop: AtomicBool,
    framer: Mutex<(MavlinkFramer, BTreeMap<String, u64>)>,
}

fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

fn listen(mut port: Box<dyn serialport::SerialPort>, listener: Arc<Listener>, mut sent: Option<Box<dyn Write + Send>>) {
    let mut buf = vec![0u8; 4096];
    while !listener.stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(n) => {
                listener.present.store(true, Ordering::Relaxed);
                listener.bytes.fetch_add(n as u64, Ordering::Relaxed);
                let mut guard = listener.framer.lock().unwrap_or_else(|e| e.into_inner());
                let (framer, counts) = &mut *guard;
                framer.push(&buf[..n]);
                while let Some((frame, _, message)) = framer.next_frame() {
                    use mavlink::Message;
                    *counts.entry(message.message_name().to_string()).or_default() += 1;
                    if let Some(out) = sent.as_mut() {
                        // A tlog entry: the arrival time in microseconds, big-endian, then the frame.
                        let ok = out.write_all(&unix_us().to_be_bytes()).and_then(|_| out.write_all(&frame));
                        if ok.is_err() {
                            sent = None;
                        }
                    }
                }
            }
            Err(e) if e.kind() == ErrorKind::TimedOut => listener.present.store(true, Ordering::Relaxed),
            // A pseudo-terminal whose other end nobody holds: the companion is not (yet) there.
            Err(e) if e.kind() == ErrorKind::BrokenPipe => {
                listener.present.store(false, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    if let Some(mut out) = sent {
        let _ = out.flush();
    }
}

/// The sonar's data port: one client at a time (the device's way); what it sends (fires,
/// keep-alives) is read and dropped, since the recording already holds the answers.
struct SonarPort {
    client: Mutex<Option<TcpStream>>,
    connections: AtomicU64,
}

fn accept_sonar(data: TcpListener, port: Arc<SonarPort>, stop: Arc<Listener>) {
    let _ = data.set_nonblocking(true);
    while !stop.stop.load(Ordering::Relaxed) {
        match data.accept() {
            Ok((stream, _)) => {
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                let _ = stream.set_write_timeout(Some(Duration::from_secs(1)));
                if let Ok(mut reader) = stream.try_clone() {
                    std::thread::spawn(move || {
                        let mut buf = [0u8; 1024];
                        while matches!(reader.read(&mut buf), Ok(n) if n > 0) {}
                    });
                }
                *port.client.lock().unwrap_or_else(|e| e.into_inner()) = Some(stream);
                port.connections.fetch_add(1, Ordering::Relaxed);
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}

/// Plays `records` out through `port` (and the sonar endpoints when given) at the recorded pace.
/// `sent` receives the companion's frames as a tlog. `on_waiting` is told once when playback
/// starts waiting for the companion.
pub fn playback(
    records: impl Iterator<Item = Result<Imported, RecordError>>,
    port: Box<dyn serialport::SerialPort>,
    sonar: Option<SonarPlayback>,
    sent: Option<Box<dyn Write + Send>>,
    options: PlaybackOptions,
    on_waiting: impl FnOnce(),
) -> Result<PlaybackReport, PlaybackError> {
    let serial_error = |e: serialport::Error| PlaybackError::Serial(e.to_string());
    let mut writer = port;
    writer.set_timeout(Duration::from_secs(1)).map_err(serial_error)?;
    let mut reader = writer.try_clone().map_err(serial_error)?;
    reader.set_timeout(Duration::from_millis(100)).map_err(serial_error)?;
    let listener = Arc::new(Listener {
        present: AtomicBool::new(false),
        bytes: AtomicU64::new(0),
        stop: AtomicBool::new(false),
        framer: Mutex::new((MavlinkFramer::new(), BTreeMap::new())),
    });
    let reading = {
        let l = listener.clone();
        std::thread::spawn(move || listen(reader, l, sent))
    };
    let sonar_port = Arc::new(SonarPort { client: Mutex::new(None), connections: AtomicU64::new(0) });
    let (status, accepting) = match sonar {
        Some(s) => {
            let (p, l) = (sonar_port.clone(), listener.clone());
            (Some((s.status, s.status_to)), Some(std::thread::spawn(move || accept_sonar(s.data, p, l))))
        }
        None => (None, None),
    };
    let mut report = PlaybackReport::default();
    let waiting = Instant::now();
    if options.wait_for_companion {
        on_waiting();
        let sonar_ready = || status.is_none() || sonar_port.connections.load(Ordering::Relaxed) > 0;
        while !(listener.present.load(Ordering::Relaxed) && sonar_ready()) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    report.waited_s = waiting.elapsed().as_secs_f64();
    let start = Instant::now();
    let mut first_t: Option<u64> = None;
    let mut last_t = 0u64;
    let result = (|| -> Result<(), PlaybackError> {
        for record in records {
            let r = record?;
            let t0 = *first_t.get_or_insert(r.t_ns);
            last_t = last_t.max(r.t_ns);
            let due = Duration::from_secs_f64(r.t_ns.saturating_sub(t0) as f64 * 1e-9 / options.speed);
            let now = start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            } else {
                report.largest_lag_s = report.largest_lag_s.max((now - due).as_secs_f64());
            }
            let sent = match r.stream {
                Stream::Mavlink => {
                    report.mavlink_records += 1;
                    report.mavlink_bytes += r.bytes.len() as u64;
                    writer.write_all(&r.bytes).is_ok()
                }
                Stream::OculusTcp => {
                    report.sonar_records += 1;
                    report.sonar_bytes += r.bytes.len() as u64;
                    let mut client = sonar_port.client.lock().unwrap_or_else(|e| e.into_inner());
                    let ok = client.as_mut().is_some_and(|c| c.write_all(&r.bytes).is_ok());
                    if !ok {
                        *client = None;
                    }
                    ok
                }
                Stream::OculusStatus => {
                    report.status_datagrams += 1;
                    status.as_ref().is_some_and(|(socket, to)| socket.send_to(&r.bytes, to).is_ok())
                }
                // Neither reaches the companion over the vehicle's links: the truth is the
                // simulator's, a pilot's request came from the page.
                Stream::GroundTruth | Stream::PilotRequest => true,
            };
            if !sent {
                report.dropped_records += 1;
            }
        }
        Ok(())
    })();
    std::thread::sleep(Duration::from_secs_f64(options.linger_s.max(0.0)));
    listener.stop.store(true, Ordering::Relaxed);
    let _ = reading.join();
    if let Some(a) = accepting {
        let _ = a.join();
    }
    result?;
    report.recorded_s = first_t.map_or(0.0, |t0| (last_t - t0) as f64 * 1e-9);
    report.wall_s = start.elapsed().as_secs_f64();
    report.sonar_connections = sonar_port.connections.load(Ordering::Relaxed);
    let guard = listener.framer.lock().unwrap_or_else(|e| e.into_inner());
    report.companion_frames = guard.0.frames;
    report.companion_skipped_bytes = guard.0.skipped_bytes;
    report.companion_messages = guard.1.clone();
    Ok(report)
}
