//! Recordings: `oislam record`, `oislam import`, `oislam ping`.

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use oislam::eval::pictures::{ping_fan_picture, ping_polar_picture, save_png};
use oislam::record::import::{import_mavlink_raw, import_oculus_dump, import_tlog};
use oislam::record::{RecordReader, RecordWriter, Stream};
use oislam::sonar::protocol::Message;
use oislam::sonar::{Framer, PolarImage};
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum ImportSource {
    /// A QGroundControl / MAVProxy telemetry log.
    Tlog {
        file: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// A raw MAVLink capture of a serial link (`cat /dev/ttyACM0 > dump.bin`): frames back to
    /// back without times, timed from the autopilot's boot-time fields.
    MavlinkRaw {
        file: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Oculus messages as received on TCP, back to back (e.g. `oc_client -o`).
    Oculus {
        file: PathBuf,
        /// The dump has no times: messages are spaced at this rate.
        #[arg(long, default_value_t = 5.0)]
        rate_hz: f64,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn import(source: ImportSource) -> Result<()> {
    let (file, out) = match &source {
        ImportSource::Tlog { file, out }
        | ImportSource::MavlinkRaw { file, out }
        | ImportSource::Oculus { file, out, .. } => (file, out),
    };
    let input =
        std::io::BufReader::new(std::fs::File::open(file).with_context(|| format!("reading {}", file.display()))?);
    let mut meta = serde_json::Map::new();
    meta.insert("imported_from".into(), file.display().to_string().into());
    let output =
        std::io::BufWriter::new(std::fs::File::create(out).with_context(|| format!("writing {}", out.display()))?);
    let writer = RecordWriter::new(output, &out.display().to_string(), 0, meta)?;
    let summary = match source {
        ImportSource::Tlog { .. } => import_tlog(input, writer)?,
        ImportSource::MavlinkRaw { .. } => import_mavlink_raw(input, writer)?,
        ImportSource::Oculus { rate_hz, .. } => {
            if !(0.1..=100.0).contains(&rate_hz) {
                bail!("--rate-hz {rate_hz} is outside 0.1..=100");
            }
            import_oculus_dump(input, writer, 0, (1e9 / rate_hz) as u64)?
        }
    };
    println!(
        "wrote {} records to {} ({} bytes skipped as garbage)",
        summary.records,
        out.display(),
        summary.skipped_bytes
    );
    if summary.interpolated > 0 {
        println!(
            "{} of them carry no boot time of their own and were timed between their neighbours",
            summary.interpolated
        );
    }
    Ok(())
}

pub fn render_ping(recording: &Path, index: usize, out: &Path, width: u32) -> Result<()> {
    if !(64..=4096).contains(&width) {
        bail!("--width {width} is outside 64..=4096");
    }
    let mut framer = Framer::new();
    let mut seen = 0;
    for rec in RecordReader::open(recording)? {
        let rec = rec?;
        if rec.stream != Stream::OculusTcp {
            continue;
        }
        framer.push(&rec.payload);
        while let Ok(Some(frame)) = framer.next_frame() {
            if let Ok(Message::SimplePing(p)) = Message::decode(&frame) {
                if seen == index {
                    let img = PolarImage::from(&*p);
                    let polar = out.with_file_name(format!("{}-polar.png", file_stem(out)));
                    let fan = out.with_file_name(format!("{}-fan.png", file_stem(out)));
                    save_png(&ping_polar_picture(&img), &polar)?;
                    save_png(&ping_fan_picture(&img, width), &fan)?;
                    println!("ping {} (id {}): wrote {} and {}", index, p.ping_id, polar.display(), fan.display());
                    return Ok(());
                }
                seen += 1;
            }
        }
    }
    bail!("{}: has {seen} pings; no ping {index}", recording.display())
}

/// Who wrote a recording, in words: the companion, the simulator (its mission) or an import.
fn recording_source(meta: &serde_json::Map<String, serde_json::Value>) -> String {
    let text = |k: &str| meta.get(k).map(|v| v.as_str().map_or_else(|| v.to_string(), str::to_string));
    if let Some(from) = text("imported_from") {
        format!("imported from {from}")
    } else if let Some(world) = text("world") {
        let trajectory = text("trajectory").unwrap_or_default();
        format!("oislam sim, {world} {trajectory}, seed {}", text("seed").unwrap_or_default())
    } else {
        text("source").unwrap_or_else(|| "unknown".into())
    }
}

pub fn file_stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "ping".into())
}

/// What a person needs of a recording; `json`: its whole metadata too.
pub fn record_info(recording: &Path, json: bool) -> Result<()> {
    let mut reader = RecordReader::open(recording)?;
    let meta = reader.metadata()?.clone();
    if json {
        println!("{}", serde_json::to_string(&meta)?);
    }
    println!("{}", recording.display());
    println!("  source  {}", recording_source(&meta));
    if let Some(tool) = meta.get("tool").and_then(|t| t.as_str()) {
        println!("  tool    {tool}");
    }
    if let Some(ns) = meta.get("created_unix_ns").and_then(|t| t.as_u64()) {
        let at = std::time::UNIX_EPOCH + std::time::Duration::from_nanos(ns);
        println!("  started {}", httpdate::fmt_http_date(at));
    }
    let mut counts = std::collections::BTreeMap::<String, (u64, u64)>::new();
    let (mut first, mut last) = (None, 0);
    let mut damage = None;
    for rec in reader.by_ref() {
        match rec {
            Ok(r) => {
                first.get_or_insert(r.t_ns);
                last = r.t_ns;
                let e = counts.entry(format!("{:?}", r.stream)).or_default();
                e.0 += 1;
                e.1 += r.payload.len() as u64;
            }
            Err(e) => damage = Some(e),
        }
    }
    if let Some(f) = first {
        println!("  span    {:.3} s", (last - f) as f64 * 1e-9);
    }
    println!("  streams");
    for (s, (n, b)) in &counts {
        println!("    {s:<14} {n:>8} records {b:>12} bytes");
    }
    match oislam::record::damage_summary(reader.damage()) {
        Some(text) => println!("  damage  {text}"),
        None if reader.truncated_tail.is_none() => println!("  damage  none"),
        None => {}
    }
    if let Some(off) = reader.truncated_tail {
        println!(
            "  damage  the last record is cut off at byte {off} (the recording was interrupted); everything before it is intact"
        );
    }
    if let Some(e) = damage {
        bail!("{e}");
    }
    Ok(())
}
