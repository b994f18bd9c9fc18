//! Oculus wire protocol: message header, status, simple fire (v1/v2) and simple ping result
//! (v1/v2), little-endian and 1-byte packed. Shared by the live client, the emulator and the
//! simulator, so that every producer and consumer agrees byte for byte.
//!
//! Layouts follow `shared/reference/oculus_protocol.md`; offsets are written once, here.
#![warn(missing_docs)]

use thiserror::Error;

/// Magic at the start of every message: the bytes `53 4F` ("SO") on the wire.
pub const OCULUS_ID: u16 = 0x4F53;
/// Bytes of the header that starts every message.
pub const HEADER_LEN: usize = 16;
/// Bytes of a status datagram, header included.
pub const STATUS_LEN: usize = 142;
/// Bytes of a v1 simple fire message, header included.
pub const FIRE_V1_LEN: usize = 53;
/// Bytes of a v2 simple fire message, header included.
pub const FIRE_V2_LEN: usize = 89;
/// Bytes of a v1 ping's fixed part (header, fire echo, ping fields), before the bearings.
pub const PING_V1_FIXED_LEN: usize = 122;
/// Bytes of a v2 ping's fixed part, before the bearings.
pub const PING_V2_FIXED_LEN: usize = 202;
/// Where real sonars put the image (the bytes between the bearings and here are filler).
pub const IMAGE_OFFSET: u32 = 2048;
/// Upper bound on a message payload we accept: 512 beams x 4 bytes x 4,000 rows with gains is
/// well below this; anything larger is a lying header.
pub const MAX_PAYLOAD: u32 = 16 << 20;
/// The M750d's part number.
pub const PART_M750D: u16 = 1032;

/// The header's `msgId` values.
pub mod msg_id {
    /// Simple fire: the client asks for pings (range, gain, mode).
    pub const SIMPLE_FIRE: u16 = 0x15;
    /// The full ping result, not documented for third parties.
    pub const PING_RESULT: u16 = 0x22;
    /// Simple ping result: one image.
    pub const SIMPLE_PING_RESULT: u16 = 0x23;
    /// User configuration (IP address, mask, DHCP).
    pub const USER_CONFIG: u16 = 0x55;
    /// ASCII log text from the sonar.
    pub const LOGS: u16 = 0x80;
    /// Header only, sent in standby.
    pub const DUMMY: u16 = 0xFF;
}

/// The simple fire's `flags` bits.
pub mod flags {
    /// `range` is metres, not percent of the maximum.
    pub const RANGE_IN_METRES: u8 = 0x01;
    /// 16-bit samples instead of 8-bit.
    pub const DATA_16BIT: u8 = 0x02;
    /// A gain word starts each range row.
    pub const SEND_GAIN: u8 = 0x04;
    /// Answer with simple ping results.
    pub const SIMPLE_RETURN: u8 = 0x08;
    /// The sonar adjusts the gain itself.
    pub const GAIN_ASSIST: u8 = 0x10;
    /// 512 beams instead of 256.
    pub const BEAMS_512: u8 = 0x40;
    /// v2 extFlags bit for 32-bit data.
    pub const EXT_DATA_32BIT: u32 = 0x200;
}

/// Why a whole message does not decode.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecodeError {
    /// Shorter than its fields need.
    #[error("message is {got} bytes, {what} needs {need}")]
    Truncated {
        /// The part being read.
        what: &'static str,
        /// Bytes it needs.
        need: usize,
        /// Bytes there are.
        got: usize,
    },
    /// The first two bytes are not the Oculus magic.
    #[error("bad magic {0:#06x}, expected 0x4f53")]
    BadMagic(u16),
    /// Not the length its header or its kind says.
    #[error("{what} is {got} bytes, expected {expected}")]
    WrongLength {
        /// The message or part.
        what: &'static str,
        /// Bytes it should have.
        expected: usize,
        /// Bytes there are.
        got: usize,
    },
    /// A ping whose fields disagree (image size, offsets, bearings).
    #[error("ping is inconsistent: {0}")]
    InconsistentPing(String),
}

/// The 16-byte header that starts every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MessageHeader {
    /// The sender's device id (the sonar's serial; 0 from clients).
    pub src_device_id: u16,
    /// The receiver's device id.
    pub dst_device_id: u16,
    /// What the message is ([`msg_id`]).
    pub msg_id: u16,
    /// Layout version: 2 for the v2 fire and ping layouts.
    pub msg_version: u16,
    /// Bytes after the header.
    pub payload_size: u32,
    /// `spare2` in older SDK headers, `partNumber` in newer ones; 0 in real pings.
    pub part_number: u16,
}

/// Little-endian reader over a message with bounds checks.
struct Le<'a> {
    buf: &'a [u8],
    what: &'static str,
}

impl<'a> Le<'a> {
    fn need(&self, off: usize, n: usize) -> Result<&'a [u8], DecodeError> {
        self.buf.get(off..off + n).ok_or(DecodeError::Truncated { what: self.what, need: off + n, got: self.buf.len() })
    }
    fn u8(&self, off: usize) -> Result<u8, DecodeError> {
        Ok(self.need(off, 1)?[0])
    }
    fn u16(&self, off: usize) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.need(off, 2)?.try_into().expect("2 bytes")))
    }
    fn i16(&self, off: usize) -> Result<i16, DecodeError> {
        Ok(i16::from_le_bytes(self.need(off, 2)?.try_into().expect("2 bytes")))
    }
    fn u32(&self, off: usize) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.need(off, 4)?.try_into().expect("4 bytes")))
    }
    fn f64(&self, off: usize) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.need(off, 8)?.try_into().expect("8 bytes")))
    }
}

fn put_u16(b: &mut Vec<u8>, v: u16) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_f64(b: &mut Vec<u8>, v: f64) {
    b.extend_from_slice(&v.to_le_bytes());
}

impl MessageHeader {
    /// Reads the header at the start of `buf`, checking the magic.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let r = Le { buf, what: "message header" };
        let magic = r.u16(0)?;
        if magic != OCULUS_ID {
            return Err(DecodeError::BadMagic(magic));
        }
        Ok(Self {
            src_device_id: r.u16(2)?,
            dst_device_id: r.u16(4)?,
            msg_id: r.u16(6)?,
            msg_version: r.u16(8)?,
            payload_size: r.u32(10)?,
            part_number: r.u16(14)?,
        })
    }

    /// Appends the header's 16 bytes to `b`.
    pub fn encode(&self, b: &mut Vec<u8>) {
        put_u16(b, OCULUS_ID);
        put_u16(b, self.src_device_id);
        put_u16(b, self.dst_device_id);
        put_u16(b, self.msg_id);
        put_u16(b, self.msg_version);
        put_u32(b, self.payload_size);
        put_u16(b, self.part_number);
    }

    /// Bytes of the whole message, header included.
    pub fn message_len(&self) -> usize {
        HEADER_LEN + self.payload_size as usize
    }
}

/// The ping configuration a client asks for, echoed inside every ping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FireConfig {
    /// 1 = low frequency (750 kHz on the M750d), 2 = high frequency (1.2 MHz).
    pub master_mode: u8,
    /// 0..=4 = 10/15/40/5/2 Hz maximum, 5 = standby.
    pub ping_rate: u8,
    /// Maximum network speed, Mbit/s (0 or 0xFF: the link's).
    pub network_speed: u8,
    /// Gamma x 255 (127 = 0.5; 0 and 255 mean 1.0).
    pub gamma: u8,
    /// The [`flags`] bits.
    pub flags: u8,
    /// Metres when `flags & RANGE_IN_METRES`, else percent of maximum range.
    pub range: f64,
    /// Gain, 0 to 100 percent.
    pub gain_percent: f64,
    /// m/s; 0 = let the sonar compute it from salinity.
    pub speed_of_sound: f64,
    /// Parts per thousand.
    pub salinity: f64,
    /// v2 only.
    pub ext_flags: u32,
    /// v2 only: reserved words (the newest SDK puts beaconLocatorFrequency in word 2).
    pub reserved: [u32; 8],
}

impl Default for FireConfig {
    fn default() -> Self {
        Self {
            master_mode: 1,
            ping_rate: 3,
            network_speed: 0xFF,
            gamma: 127,
            flags: flags::RANGE_IN_METRES | flags::SIMPLE_RETURN | flags::BEAMS_512,
            range: 30.0,
            gain_percent: 50.0,
            speed_of_sound: 0.0,
            salinity: 35.0,
            ext_flags: 0,
            reserved: [0; 8],
        }
    }
}

/// Which layout generation a fire or ping message uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `SimpleFire` / `SimplePingResult`.
    V1,
    /// `SimpleFire2` / `SimplePingResult2`.
    V2,
}

impl Layout {
    /// Header `msgVersion` 2 means v2; anything else (real v1 pings carry 0) means v1.
    pub fn from_msg_version(v: u16) -> Self {
        if v == 2 { Layout::V2 } else { Layout::V1 }
    }
}

impl FireConfig {
    /// The beams asked for: 512 or 256.
    pub fn beams(&self) -> u16 {
        if self.flags & flags::BEAMS_512 != 0 { 512 } else { 256 }
    }

    /// Bytes per sample asked for by the flags.
    pub fn sample_size(&self) -> usize {
        match (self.flags & flags::DATA_16BIT != 0, self.ext_flags & flags::EXT_DATA_32BIT != 0) {
            (_, true) => 4,
            (true, false) => 2,
            (false, false) => 1,
        }
    }

    /// Decodes the body at offset 16 of a fire message or a ping's echo.
    fn decode_body(r: &Le, layout: Layout) -> Result<Self, DecodeError> {
        let mut c = FireConfig {
            master_mode: r.u8(16)?,
            ping_rate: r.u8(17)?,
            network_speed: r.u8(18)?,
            gamma: r.u8(19)?,
            flags: r.u8(20)?,
            range: r.f64(21)?,
            gain_percent: r.f64(29)?,
            speed_of_sound: r.f64(37)?,
            salinity: r.f64(45)?,
            ext_flags: 0,
            reserved: [0; 8],
        };
        if layout == Layout::V2 {
            c.ext_flags = r.u32(53)?;
            for (i, w) in c.reserved.iter_mut().enumerate() {
                *w = r.u32(57 + 4 * i)?;
            }
        }
        Ok(c)
    }

    fn encode_body(&self, b: &mut Vec<u8>, layout: Layout) {
        b.extend_from_slice(&[self.master_mode, self.ping_rate, self.network_speed, self.gamma, self.flags]);
        put_f64(b, self.range);
        put_f64(b, self.gain_percent);
        put_f64(b, self.speed_of_sound);
        put_f64(b, self.salinity);
        if layout == Layout::V2 {
            put_u32(b, self.ext_flags);
            for w in self.reserved {
                put_u32(b, w);
            }
        }
    }
}

/// A `SimpleFire` message (client to sonar).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimpleFire {
    /// The message header.
    pub header: MessageHeader,
    /// v1 or v2.
    pub layout: Layout,
    /// What is asked for.
    pub config: FireConfig,
}

impl SimpleFire {
    /// A fire message to the sonar `dst_device_id`, its header filled in for `layout`.
    pub fn new(config: FireConfig, layout: Layout, dst_device_id: u16) -> Self {
        let (version, len) = match layout {
            Layout::V1 => (1, FIRE_V1_LEN),
            Layout::V2 => (2, FIRE_V2_LEN),
        };
        let header = MessageHeader {
            dst_device_id,
            msg_id: msg_id::SIMPLE_FIRE,
            msg_version: version,
            payload_size: (len - HEADER_LEN) as u32,
            ..Default::default()
        };
        Self { header, layout, config }
    }

    /// Accepts what real clients send: payloadSize 37 or 73, and also 0 (the Blueprint viewer
    /// never sets it), in which case the version and the bytes present decide.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let header = MessageHeader::decode(buf)?;
        let layout = match header.payload_size {
            73 => Layout::V2,
            37 => Layout::V1,
            _ if header.msg_version == 2 && buf.len() >= FIRE_V2_LEN => Layout::V2,
            _ => Layout::V1,
        };
        let r = Le { buf, what: "simple fire" };
        let config = FireConfig::decode_body(&r, layout)?;
        Ok(Self { header, layout, config })
    }

    /// The message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(FIRE_V2_LEN);
        self.header.encode(&mut b);
        self.config.encode_body(&mut b, self.layout);
        b
    }
}

/// The 142-byte status datagram broadcast on UDP 52102 about once a second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusMessage {
    /// The message header.
    pub header: MessageHeader,
    /// The sonar's id.
    pub device_id: u32,
    /// 1: imaging sonar.
    pub device_type: u16,
    /// The model ([`PART_M750D`]).
    pub part_number: u16,
    /// Status bits (see the accessors below).
    pub status: u32,
    /// (version, date) of the two ARM programs and the FPGA bitfile.
    pub firmware: [(u32, u32); 3],
    /// IPv4 addresses as octets in wire order (network byte order).
    pub ip_addr: [u8; 4],
    /// The network mask.
    pub ip_mask: [u8; 4],
    /// The address of the TCP client connected now.
    pub connected_ip_addr: [u8; 4],
    /// The MAC address, in printed order.
    pub mac_addr: [u8; 6],
    /// Eight temperatures, deg C (the seventh is the sonar's).
    pub temperature: [f64; 8],
    /// Pressure (units undocumented).
    pub pressure: f64,
}

impl StatusMessage {
    /// Master status (bits 0-2): 3 = main application running.
    pub fn master_state(&self) -> u32 {
        self.status & 0x7
    }
    /// Temperature state (bits 14-15): 0 good, 1 overheat (reduced rate), 3 over-max (shutdown).
    pub fn temperature_state(&self) -> u32 {
        (self.status >> 14) & 0x3
    }
    /// Bit 16: transmit circuit failure.
    pub fn transmit_failure(&self) -> bool {
        self.status & (1 << 16) != 0
    }

    /// Decodes a whole status datagram.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        if buf.len() != STATUS_LEN {
            return Err(DecodeError::WrongLength { what: "status datagram", expected: STATUS_LEN, got: buf.len() });
        }
        let header = MessageHeader::decode(buf)?;
        let r = Le { buf, what: "status" };
        let octets = |off: usize| -> Result<[u8; 4], DecodeError> { Ok(r.need(off, 4)?.try_into().expect("4 bytes")) };
        let mut temperature = [0.0; 8];
        for (i, t) in temperature.iter_mut().enumerate() {
            *t = r.f64(70 + 8 * i)?;
        }
        Ok(Self {
            header,
            device_id: r.u32(16)?,
            device_type: r.u16(20)?,
            part_number: r.u16(22)?,
            status: r.u32(24)?,
            firmware: [(r.u32(28)?, r.u32(32)?), (r.u32(36)?, r.u32(40)?), (r.u32(44)?, r.u32(48)?)],
            ip_addr: octets(52)?,
            ip_mask: octets(56)?,
            connected_ip_addr: octets(60)?,
            mac_addr: r.need(64, 6)?.try_into().expect("6 bytes"),
            temperature,
            pressure: r.f64(134)?,
        })
    }

    /// The datagram's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(STATUS_LEN);
        MessageHeader { payload_size: (STATUS_LEN - HEADER_LEN) as u32, ..self.header }.encode(&mut b);
        put_u32(&mut b, self.device_id);
        put_u16(&mut b, self.device_type);
        put_u16(&mut b, self.part_number);
        put_u32(&mut b, self.status);
        for (v, d) in self.firmware {
            put_u32(&mut b, v);
            put_u32(&mut b, d);
        }
        b.extend_from_slice(&self.ip_addr);
        b.extend_from_slice(&self.ip_mask);
        b.extend_from_slice(&self.connected_ip_addr);
        b.extend_from_slice(&self.mac_addr);
        for t in self.temperature {
            put_f64(&mut b, t);
        }
        put_f64(&mut b, self.pressure);
        b
    }
}

/// A `SimplePingResult` (v1) or `SimplePingResult2` (v2): one sonar image.
#[derive(Debug, Clone, PartialEq)]
pub struct SimplePing {
    /// The message header.
    pub header: MessageHeader,
    /// v1 or v2.
    pub layout: Layout,
    /// The fire configuration echoed by the sonar (its pingRate byte is junk on real units).
    pub fire: FireConfig,
    /// Increments by one per ping.
    pub ping_id: u32,
    /// Status bits, as in the status datagram.
    pub status: u32,
    /// Carrier frequency, Hz.
    pub frequency: f64,
    /// Water temperature, deg C.
    pub temperature: f64,
    /// Pressure, bar.
    pub pressure: f64,
    /// v2 only, degrees.
    pub heading: f64,
    /// The sonar's pitch, degrees.
    pub pitch: f64,
    /// The sonar's roll, degrees.
    pub roll: f64,
    /// The sound speed the ranges were computed with, m/s.
    pub speed_of_sound_used: f64,
    /// Seconds since sonar power-up (v1 carries a firmware-dependent u32; kept as read).
    pub ping_start_time: f64,
    /// 0 = 8-bit, 1 = 16-bit, 2 = 24-bit, 3 = 32-bit.
    pub data_size: u8,
    /// Metres per range row.
    pub range_resolution: f64,
    /// Range rows.
    pub n_ranges: u16,
    /// Beams.
    pub n_beams: u16,
    /// v2 only.
    pub spare: [u32; 4],
    /// Where the image starts, bytes from the start of the message (2048 on real sonars).
    pub image_offset: u32,
    /// Beam bearings, hundredths of a degree, negative to positive (port to starboard).
    pub bearings: Vec<i16>,
    /// Per-row gain words, present when the sonar sent them (flags bit 2).
    pub gains: Option<Vec<u32>>,
    /// Samples, range-major (row 0 nearest), `n_beams` per row, little-endian, `sample_size`
    /// bytes each, without the gain words.
    pub image: Vec<u8>,
}

impl SimplePing {
    /// Bytes per sample, from `data_size`.
    pub fn sample_size(&self) -> usize {
        self.data_size as usize + 1
    }

    fn fixed_len(layout: Layout) -> usize {
        match layout {
            Layout::V1 => PING_V1_FIXED_LEN,
            Layout::V2 => PING_V2_FIXED_LEN,
        }
    }

    /// Bytes of the image block as it goes on the wire (with gain words if present).
    pub fn image_size(&self) -> usize {
        let row = self.n_beams as usize * self.sample_size() + if self.gains.is_some() { 4 } else { 0 };
        row * self.n_ranges as usize
    }

    /// Decodes a whole ping, checking that its sizes and offsets agree.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let header = MessageHeader::decode(buf)?;
        let layout = Layout::from_msg_version(header.msg_version);
        let r = Le { buf, what: "simple ping" };
        let fire = FireConfig::decode_body(&r, layout)?;
        // Offsets of the fields after the fire echo differ between the layouts.
        let (o, fixed) = match layout {
            Layout::V1 => (FIRE_V1_LEN, PING_V1_FIXED_LEN),
            Layout::V2 => (FIRE_V2_LEN, PING_V2_FIXED_LEN),
        };
        r.need(0, fixed)?;
        let ping_id = r.u32(o)?;
        let status = r.u32(o + 4)?;
        let frequency = r.f64(o + 8)?;
        let temperature = r.f64(o + 16)?;
        let pressure = r.f64(o + 24)?;
        let (heading, pitch, roll, sos, start, o2) = match layout {
            Layout::V1 => (0.0, 0.0, 0.0, r.f64(o + 32)?, r.u32(o + 40)? as f64, o + 44),
            Layout::V2 => (r.f64(o + 32)?, r.f64(o + 40)?, r.f64(o + 48)?, r.f64(o + 56)?, r.f64(o + 64)?, o + 72),
        };
        let data_size = r.u8(o2)?;
        let range_resolution = r.f64(o2 + 1)?;
        let n_ranges = r.u16(o2 + 9)?;
        let n_beams = r.u16(o2 + 11)?;
        let mut spare = [0u32; 4];
        let o3 = match layout {
            Layout::V1 => o2 + 13,
            Layout::V2 => {
                for (i, s) in spare.iter_mut().enumerate() {
                    *s = r.u32(o2 + 13 + 4 * i)?;
                }
                o2 + 29
            }
        };
        let image_offset = r.u32(o3)?;
        let image_size = r.u32(o3 + 4)? as usize;
        let message_size = r.u32(o3 + 8)? as usize;
        let bad = |m: String| DecodeError::InconsistentPing(m);
        if message_size != header.message_len() || message_size != buf.len() {
            return Err(bad(format!(
                "messageSize {message_size}, header says {}, got {} bytes",
                header.message_len(),
                buf.len()
            )));
        }
        if data_size > 3 {
            return Err(bad(format!("dataSize {data_size} is not 0..=3")));
        }
        let bearing_end = fixed + 2 * n_beams as usize;
        if (image_offset as usize) < bearing_end || image_offset as usize + image_size > buf.len() {
            return Err(bad(format!(
                "image at {image_offset}+{image_size} does not fit between the bearings (end {bearing_end}) and the message end {}",
                buf.len()
            )));
        }
        let bearings = (0..n_beams as usize).map(|i| r.i16(fixed + 2 * i)).collect::<Result<Vec<_>, _>>()?;
        let sample = data_size as usize + 1;
        let plain_row = n_beams as usize * sample;
        let rows = n_ranges as usize;
        // Gains: trust the size over the flag (v2 sonars may ignore the request).
        let with_gain = if image_size == rows * plain_row {
            false
        } else if image_size == rows * (plain_row + 4) {
            true
        } else {
            return Err(bad(format!(
                "imageSize {image_size} is neither {rows} x {plain_row} nor {rows} x ({plain_row} + 4)"
            )));
        };
        let block = &buf[image_offset as usize..image_offset as usize + image_size];
        let (gains, image) = if with_gain {
            let stride = plain_row + 4;
            let mut g = Vec::with_capacity(rows);
            let mut img = Vec::with_capacity(rows * plain_row);
            for row in block.chunks_exact(stride) {
                g.push(u32::from_le_bytes(row[..4].try_into().expect("4 bytes")));
                img.extend_from_slice(&row[4..]);
            }
            (Some(g), img)
        } else {
            (None, block.to_vec())
        };
        Ok(Self {
            header,
            layout,
            fire,
            ping_id,
            status,
            frequency,
            temperature,
            pressure,
            heading,
            pitch,
            roll,
            speed_of_sound_used: sos,
            ping_start_time: start,
            data_size,
            range_resolution,
            n_ranges,
            n_beams,
            spare,
            image_offset,
            bearings,
            gains,
            image,
        })
    }

    /// Encodes the message; `header.payload_size`, the image size and the message size are
    /// computed here so that they always agree.
    pub fn encode(&self) -> Vec<u8> {
        let fixed = Self::fixed_len(self.layout);
        let image_offset = (self.image_offset as usize).max(fixed + 2 * self.bearings.len());
        let image_size = self.image_size();
        let total = image_offset + image_size;
        let mut b = Vec::with_capacity(total);
        let header = MessageHeader {
            msg_id: msg_id::SIMPLE_PING_RESULT,
            msg_version: if self.layout == Layout::V2 { 2 } else { 0 },
            payload_size: (total - HEADER_LEN) as u32,
            ..self.header
        };
        header.encode(&mut b);
        self.fire.encode_body(&mut b, self.layout);
        put_u32(&mut b, self.ping_id);
        put_u32(&mut b, self.status);
        put_f64(&mut b, self.frequency);
        put_f64(&mut b, self.temperature);
        put_f64(&mut b, self.pressure);
        match self.layout {
            Layout::V1 => {
                put_f64(&mut b, self.speed_of_sound_used);
                put_u32(&mut b, self.ping_start_time as u32);
            }
            Layout::V2 => {
                put_f64(&mut b, self.heading);
                put_f64(&mut b, self.pitch);
                put_f64(&mut b, self.roll);
                put_f64(&mut b, self.speed_of_sound_used);
                put_f64(&mut b, self.ping_start_time);
            }
        }
        b.push(self.data_size);
        put_f64(&mut b, self.range_resolution);
        put_u16(&mut b, self.n_ranges);
        put_u16(&mut b, self.n_beams);
        if self.layout == Layout::V2 {
            for s in self.spare {
                put_u32(&mut b, s);
            }
        }
        put_u32(&mut b, image_offset as u32);
        put_u32(&mut b, image_size as u32);
        put_u32(&mut b, total as u32);
        debug_assert_eq!(b.len(), fixed);
        for &br in &self.bearings {
            b.extend_from_slice(&br.to_le_bytes());
        }
        b.resize(image_offset, 0);
        let row = self.n_beams as usize * self.sample_size();
        match &self.gains {
            Some(g) => {
                for (r, gain) in self.image.chunks_exact(row).zip(g) {
                    put_u32(&mut b, *gain);
                    b.extend_from_slice(r);
                }
            }
            None => b.extend_from_slice(&self.image),
        }
        b
    }
}

/// Any message that can arrive on the TCP data stream (or a status datagram).
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// A status datagram.
    Status(Box<StatusMessage>),
    /// A fire request (what a client sends; the emulator receives it).
    SimpleFire(SimpleFire),
    /// One image.
    SimplePing(Box<SimplePing>),
    /// Header only: what a sonar in standby sends instead of pings.
    Dummy(MessageHeader),
    /// ASCII text from the sonar (msgId 0x80).
    Logs {
        /// The message header.
        header: MessageHeader,
        /// The text.
        text: String,
    },
    /// User configuration (msgId 0x55): IP, mask (wire byte order) and DHCP flag.
    UserConfig {
        /// The message header.
        header: MessageHeader,
        /// The address (0 asks the sonar to send its configuration).
        ip_addr: [u8; 4],
        /// The mask.
        ip_mask: [u8; 4],
        /// Nonzero: DHCP.
        dhcp_enable: u32,
    },
    /// Anything else (e.g. the full 0x22 ping result, not available to third parties).
    Other {
        /// The message header.
        header: MessageHeader,
        /// The bytes after it.
        payload: Vec<u8>,
    },
}

impl Message {
    /// Decodes one whole message (as returned by [`super::Framer`]).
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let header = MessageHeader::decode(buf)?;
        let fire_without_size = header.msg_id == msg_id::SIMPLE_FIRE && header.payload_size == 0;
        if buf.len() != header.message_len() && !(fire_without_size && buf.len() == FIRE_V1_LEN) {
            return Err(DecodeError::WrongLength { what: "message", expected: header.message_len(), got: buf.len() });
        }
        let payload = &buf[HEADER_LEN..];
        Ok(match header.msg_id {
            msg_id::SIMPLE_PING_RESULT => Message::SimplePing(Box::new(SimplePing::decode(buf)?)),
            msg_id::SIMPLE_FIRE => Message::SimpleFire(SimpleFire::decode(buf)?),
            msg_id::DUMMY => Message::Dummy(header),
            msg_id::LOGS => Message::Logs { header, text: String::from_utf8_lossy(payload).into_owned() },
            msg_id::USER_CONFIG => {
                let r = Le { buf, what: "user config" };
                Message::UserConfig {
                    header,
                    ip_addr: r.need(16, 4)?.try_into().expect("4 bytes"),
                    ip_mask: r.need(20, 4)?.try_into().expect("4 bytes"),
                    dhcp_enable: r.u32(24)?,
                }
            }
            _ if buf.len() == STATUS_LEN && header.payload_size == (STATUS_LEN - HEADER_LEN) as u32 => {
                Message::Status(Box::new(StatusMessage::decode(buf)?))
            }
            _ => Message::Other { header, payload: payload.to_vec() },
        })
    }
}
