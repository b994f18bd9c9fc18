//! The emulated sonar over loopback, talked to the way real clients talk to the device.

use oislam::sim::{MissionConfig, builtin_world, resolve_trajectory};
use oislam::sonar::Framer;
use oislam::sonar::protocol::{FIRE_V1_LEN, FireConfig, Layout, Message, SimpleFire, StatusMessage, flags};
use oislam_hil::oculus::{Endpoints, SonarEmulator};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn next_messages(
    stream: &mut TcpStream,
    framer: &mut Framer,
    want: impl Fn(&Message) -> bool,
    n: usize,
) -> Vec<Message> {
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut got = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    while got.len() < n {
        assert!(Instant::now() < deadline, "timed out with {} of {n} messages", got.len());
        let k = stream.read(&mut buf).expect("read");
        assert!(k > 0, "emulator closed the connection");
        framer.push(&buf[..k]);
        while let Some(frame) = framer.next_frame().expect("clean framing") {
            let m = Message::decode(&frame).expect("decodable");
            if want(&m) {
                got.push(m);
            }
        }
    }
    got
}

#[test]
fn fires_pings_standby_and_status_over_loopback() {
    let world = builtin_world("val-marina").unwrap();
    let trajectory = resolve_trajectory("fly-through-lr", &world, 0).unwrap();
    let status_rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    status_rx.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let endpoints = Endpoints {
        data: TcpListener::bind("127.0.0.1:0").unwrap(),
        status: UdpSocket::bind("127.0.0.1:0").unwrap(),
        status_to: status_rx.local_addr().unwrap(),
    };
    let addr = endpoints.data.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let server = std::thread::spawn(move || {
        let mut emu = SonarEmulator::new(world, &trajectory, MissionConfig::default(), 4.0);
        emu.serve(&endpoints, &stop2).unwrap();
    });

    // The status datagram comes first, at the device's size.
    let mut dgram = [0u8; 512];
    let (n, _) = status_rx.recv_from(&mut dgram).unwrap();
    let status = StatusMessage::decode(&dgram[..n]).unwrap();
    assert_eq!((n, status.part_number, status.master_state()), (142, 1032, 3));

    // A v1 fire as the Blueprint viewer sends it: 53 bytes with payloadSize 0.
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let fire = FireConfig {
        range: 20.0,
        ping_rate: 0,
        flags: flags::RANGE_IN_METRES | flags::SIMPLE_RETURN,
        ..FireConfig::default()
    };
    let mut v1 = SimpleFire::new(fire, Layout::V1, 0).encode();
    v1[8..10].copy_from_slice(&0u16.to_le_bytes());
    v1[10..14].copy_from_slice(&0u32.to_le_bytes());
    assert_eq!(v1.len(), FIRE_V1_LEN);
    stream.write_all(&v1).unwrap();
    let mut framer = Framer::new();
    let pings = next_messages(&mut stream, &mut framer, |m| matches!(m, Message::SimplePing(_)), 3);
    for (i, m) in pings.iter().enumerate() {
        let Message::SimplePing(p) = m else { unreachable!() };
        assert_eq!(p.header.msg_version, 0, "a v1 fire gets v1 pings");
        assert_eq!((p.n_beams, p.fire.range, p.fire.master_mode), (256, 20.0, 1));
        assert!((p.n_ranges as f64 * p.range_resolution - 20.0).abs() < 0.2);
        if i > 0 {
            let Message::SimplePing(prev) = &pings[i - 1] else { unreachable!() };
            assert_eq!(p.ping_id, prev.ping_id + 1);
        }
    }

    // v2 with 512 beams, then standby: dummies instead of pings.
    let fire2 = FireConfig { flags: fire.flags | flags::BEAMS_512, ..fire };
    stream.write_all(&SimpleFire::new(fire2, Layout::V2, 0).encode()).unwrap();
    let v2 = next_messages(
        &mut stream,
        &mut framer,
        |m| matches!(m, Message::SimplePing(p) if p.header.msg_version == 2),
        1,
    );
    let Message::SimplePing(p) = &v2[0] else { unreachable!() };
    assert_eq!(p.n_beams, 512);
    stream.write_all(&SimpleFire::new(FireConfig { ping_rate: 5, ..fire2 }, Layout::V2, 0).encode()).unwrap();
    next_messages(&mut stream, &mut framer, |m| matches!(m, Message::Dummy(_)), 1);

    // The configuration outlives the connection: a new client gets dummies without firing.
    drop(stream);
    let mut again = TcpStream::connect(addr).unwrap();
    again.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    next_messages(&mut again, &mut Framer::new(), |m| matches!(m, Message::Dummy(_)), 1);
    let (n, _) = status_rx.recv_from(&mut dgram).unwrap();
    assert_eq!(StatusMessage::decode(&dgram[..n]).unwrap().connected_ip_addr, [127, 0, 0, 1]);

    stop.store(true, Ordering::Relaxed);
    server.join().unwrap();
}
