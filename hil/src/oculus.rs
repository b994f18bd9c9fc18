//! An emulated Oculus M750d: status datagrams about once a second, the TCP data port, fire
//! messages accepted in every form real clients send (v1 or v2, payloadSize 0, 37 or 73), pings
//! at the requested rate synthesised at the vehicle's true pose, dummies in standby, and the
//! last configuration kept across client reconnects (as the real sonar keeps it across power
//! cycles).

use oislam::sim::mission::{MissionConfig, ping_message, status_message};
use oislam::sim::sonar::{AcousticScene, PingGeometry, SonarSynthesizer, speed_of_sound};
use oislam::sim::vehicle::{Vehicle, VehicleLimits, VehicleState};
use oislam::sim::{Trajectory, World};
use oislam::sonar::protocol::{FireConfig, Layout, Message, MessageHeader, SimpleFire, msg_id};
use oislam::sonar::{Framer, M750D_DEVICE_ID};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Maximum ping rate of a `pingRate` value; `None` is standby.
pub fn ping_rate_hz(code: u8) -> Option<f64> {
    match code {
        0 => Some(10.0),
        1 => Some(15.0),
        2 => Some(40.0),
        3 => Some(5.0),
        4 => Some(2.0),
        _ => None,
    }
}

/// The sonar's own state: what it was last asked for and what it has sent.
#[derive(Debug, Clone)]
pub struct SonarState {
    pub fire: Option<(FireConfig, Layout)>,
    pub next_ping_id: u32,
    pub fires_received: u64,
}

impl SonarState {
    /// Applies one message from the client; fires are the only ones that change the state.
    pub fn handle(&mut self, message: &Message) {
        if let Message::SimpleFire(SimpleFire { config, layout, .. }) = message {
            self.fire = Some((*config, *layout));
            self.fires_received += 1;
        }
    }

    /// Seconds between pings for the current request: the requested rate, capped by the two-way
    /// travel time to the set range. `None` in standby or before any fire.
    pub fn ping_interval(&self, sound_speed: f64) -> Option<f64> {
        let (fire, _) = self.fire?;
        let rate = ping_rate_hz(fire.ping_rate)?;
        let travel = 2.0 * fire.range.clamp(0.1, 120.0) / sound_speed;
        Some((1.0 / rate).max(travel))
    }
}

/// Where the emulator listens and whom it tells it exists.
pub struct Endpoints {
    pub data: TcpListener,
    pub status: UdpSocket,
    pub status_to: SocketAddr,
}

/// What the sonar is told to do wrong, by the fault scenario.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SonarFaults {
    /// No pings or dummies.
    pub silent: bool,
    /// Status bits or'ed into the broadcast (1 << 14 overheat, 1 << 16 transmit failure).
    pub status_bits: u32,
}

/// What happened in one turn, for the run's report.
#[derive(Debug, Clone, Copy, Default)]
pub struct SonarEvents {
    pub pings_sent: u32,
    pub fires_received: u32,
    pub client_connected: bool,
}

/// The device itself, stepped by whoever owns the simulated vehicle: one client at a time on
/// the data port, like the real one.
pub struct SonarDevice {
    world: World,
    config: MissionConfig,
    scene: AcousticScene,
    rng: ChaCha8Rng,
    pub state: SonarState,
    sound_speed: f64,
    client: Option<(TcpStream, SocketAddr, Framer, Vec<u8>)>,
    next_status: f64,
    next_dummy: f64,
    next_ping: f64,
}

impl SonarDevice {
    pub fn new(world: World, config: MissionConfig, water_depth_m: f64) -> Self {
        let scene = AcousticScene::of_mission(&world, &config.sonar);
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(2);
        let sound_speed = speed_of_sound(config.sonar.water_temperature_c, 35.0, water_depth_m);
        Self {
            world,
            config,
            scene,
            rng,
            state: SonarState { fire: None, next_ping_id: 1, fires_received: 0 },
            sound_speed,
            client: None,
            next_status: 0.0,
            next_dummy: 0.0,
            next_ping: 0.0,
        }
    }

    fn ping_bytes(&mut self, fire: &FireConfig, layout: Layout, s: &VehicleState) -> Vec<u8> {
        let geometry = PingGeometry {
            pose: self.config.mounting.sonar_pose(&s.pose),
            depth_m: s.depth + self.config.mounting.z_m,
            tilt_deg: self.config.mounting.tilt_deg,
        };
        // The synthesiser is cheap to build next to a ping and follows every change of request.
        let synth = SonarSynthesizer::new(self.config.sonar, *fire, self.sound_speed);
        let image = synth.synthesize(&self.scene, &geometry, &mut self.rng);
        let heading = self.world.georef.x_axis_heading_deg.to_radians();
        let uptime = s.t + self.config.autopilot_uptime_s;
        let ping = ping_message(fire, layout, self.state.next_ping_id, uptime, self.sound_speed, &image, s, heading);
        self.state.next_ping_id = self.state.next_ping_id.wrapping_add(1);
        ping.encode()
    }

    /// Drops the data connection, as a sonar reboot or a cable fault would.
    pub fn reset_connection(&mut self) {
        self.client = None;
    }

    /// One turn at simulation time `sim_t` with the vehicle in state `s`.
    pub fn turn(
        &mut self,
        sim_t: f64,
        s: &VehicleState,
        endpoints: &Endpoints,
        faults: SonarFaults,
    ) -> io::Result<SonarEvents> {
        let mut events = SonarEvents::default();
        if self.client.is_none()
            && let Ok((stream, peer)) = endpoints.data.accept()
        {
            stream.set_nonblocking(true)?;
            stream.set_nodelay(true)?;
            self.client = Some((stream, peer, Framer::new(), Vec::new()));
            events.client_connected = true;
        }
        if sim_t >= self.next_status {
            self.next_status = sim_t + 1.0;
            let mut status = status_message(faults.status_bits);
            // Announce where the data port really is (an emulator on loopback is not on the
            // device's 192.168.2.42).
            if let Ok(std::net::SocketAddr::V4(a)) = endpoints.data.local_addr()
                && !a.ip().is_unspecified()
            {
                status.ip_addr = a.ip().octets();
            }
            status.connected_ip_addr = match self.client.as_ref().map(|c| c.1.ip()) {
                Some(std::net::IpAddr::V4(ip)) => ip.octets(),
                _ => [0; 4],
            };
            // A lost datagram is what UDP does; the next one follows in a second.
            let _ = endpoints.status.send_to(&status.encode(), endpoints.status_to);
        }
        let mut drop_client = false;
        let mut outgoing = Vec::new();
        if let Some((stream, _, framer, _)) = self.client.as_mut() {
            let mut buf = [0u8; 4096];
            match stream.read(&mut buf) {
                Ok(0) => drop_client = true,
                Ok(n) => framer.push(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(_) => drop_client = true,
            }
            loop {
                match framer.next_frame() {
                    Ok(Some(frame)) => {
                        if let Ok(m) = Message::decode(&frame) {
                            if matches!(m, Message::SimpleFire(_)) {
                                events.fires_received += 1;
                            }
                            self.state.handle(&m);
                        }
                    }
                    Ok(None) => break,
                    Err(_) => continue,
                }
            }
        }
        if self.client.is_some() && !faults.silent {
            match (self.state.fire, self.state.ping_interval(self.sound_speed)) {
                (Some((fire, layout)), Some(interval)) if sim_t >= self.next_ping => {
                    self.next_ping = sim_t + interval;
                    outgoing = self.ping_bytes(&fire, layout, s);
                    events.pings_sent += 1;
                }
                (Some(_), None) if sim_t >= self.next_dummy => {
                    self.next_dummy = sim_t + 1.0;
                    MessageHeader { src_device_id: M750D_DEVICE_ID, msg_id: msg_id::DUMMY, ..Default::default() }
                        .encode(&mut outgoing);
                }
                _ => {}
            }
        }
        if let Some((stream, _, _, out)) = self.client.as_mut() {
            out.extend(outgoing);
            // Write what the socket takes now; the rest waits for the next turn.
            while !out.is_empty() {
                match stream.write(out) {
                    Ok(0) => {
                        drop_client = true;
                        break;
                    }
                    Ok(n) => {
                        out.drain(..n);
                    }
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                    Err(_) => {
                        drop_client = true;
                        break;
                    }
                }
            }
        }
        if drop_client {
            self.client = None;
        }
        Ok(events)
    }
}

/// The sonar alone, flying its own copy of the trajectory in real time (or `speed` times it).
pub struct SonarEmulator {
    vehicle: Vehicle,
    pub device: SonarDevice,
    step_s: f64,
    speed: f64,
}

impl SonarEmulator {
    pub fn new(world: World, trajectory: &Trajectory, config: MissionConfig, speed: f64) -> Self {
        let step_s = config.step_s;
        Self {
            vehicle: Vehicle::new(trajectory, VehicleLimits::default()),
            device: SonarDevice::new(world, config, trajectory.depth_m),
            step_s,
            speed,
        }
    }

    /// Serves until `stop` is set or the trajectory ends.
    pub fn serve(&mut self, endpoints: &Endpoints, stop: &AtomicBool) -> io::Result<()> {
        endpoints.data.set_nonblocking(true)?;
        let start = Instant::now();
        let mut sim_t = 0.0;
        while !stop.load(Ordering::Relaxed) && !self.vehicle.finished() {
            let now = start.elapsed().as_secs_f64() * self.speed;
            while sim_t < now {
                self.vehicle.step(self.step_s);
                sim_t += self.step_s;
            }
            self.device.turn(sim_t, &self.vehicle.state, endpoints, SonarFaults::default())?;
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}
