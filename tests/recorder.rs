//! The recorder against a kill -9 mid-write and a full disk.

use oislam::record::{RecordReader, Recorder, Stream};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

const CHILD: &str = "OISLAM_RECORDER_CHILD";

/// The writer side, run in a child process: records every millisecond of record time, flushed
/// every second of it, reporting each flush on stdout, until killed.
#[test]
fn recorder_child_process() {
    let Ok(path) = std::env::var(CHILD) else { return };
    let mut r = Recorder::create(std::path::Path::new(&path), 0, Default::default(), 1.0).unwrap();
    let payload = vec![0xABu8; 700];
    let mut reported = 0;
    for i in 0u64.. {
        r.write(Stream::OculusTcp, i * 1_000_000, &payload);
        if r.flushed != reported {
            reported = r.flushed;
            println!("flushed {reported}");
        }
    }
}

#[test]
fn a_kill_9_mid_write_loses_at_most_the_last_second() {
    let path = std::env::temp_dir().join(format!("oislam-kill-{}.oisrec", std::process::id()));
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "recorder_child_process", "--nocapture", "--test-threads", "1"])
        .env(CHILD, &path)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut flushed = 0u64;
    while flushed < 5_000 {
        let Some(Ok(line)) = lines.next() else { panic!("the writer stopped") };
        if let Some(n) = line.strip_prefix("flushed ") {
            flushed = n.trim().parse().unwrap();
        }
    }
    child.kill().unwrap(); // SIGKILL: no destructor, no flush
    child.wait().unwrap();
    let mut reader = RecordReader::open(&path).unwrap();
    let records: Vec<_> = reader.by_ref().collect();
    assert!(records.iter().all(|r| r.is_ok()), "a killed recording must read without corruption errors");
    let n = records.len() as u64;
    // Everything reported flushed is there; at most a second of records (1,000) beyond it
    // can be missing, and at most one record is cut off.
    assert!(n >= flushed, "{n} records read, {flushed} were flushed");
    let last = records.last().unwrap().as_ref().unwrap();
    assert_eq!(last.t_ns, (n - 1) * 1_000_000, "records are complete and in order");
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_full_disk_is_reported_and_recording_stops_without_a_panic() {
    let full = std::path::Path::new("/dev/full");
    if !full.exists() {
        eprintln!("SKIPPED: no /dev/full on this system");
        return;
    }
    match Recorder::create(full, 0, Default::default(), 1.0) {
        Err(e) => assert!(e.to_string().contains("/dev/full"), "{e}"),
        Ok(mut r) => {
            for i in 0..10_000u64 {
                r.write(Stream::Mavlink, i * 1_000_000, &[1, 2, 3]);
            }
            let failure = r.close(10_000_000_000).expect("the failure is reported");
            assert!(failure.contains("/dev/full"), "{failure}");
        }
    }
    let e =
        Recorder::create(std::path::Path::new("/nonexistent-dir/x.oisrec"), 0, Default::default(), 1.0).err().unwrap();
    assert!(e.to_string().contains("/nonexistent-dir/x.oisrec"), "{e}");
}
