//! The recorder against a kill -9 mid-write and a full disk.

mod common;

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
    let path = common::scratch_dir("recorder-kill").join("kill.oisrec");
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

mod damage {
    //! A recording damaged in the middle (a failing card, a bad copy) loses only the records the
    //! damage touches: the reader skips them and resynchronises on the next record that checks.
    use oislam::record::{RecordReader, RecordWriter, Stream};
    use proptest::prelude::*;

    /// A recording's bytes, where each record starts and ends, and the payloads.
    struct Recording {
        bytes: Vec<u8>,
        spans: Vec<(usize, usize)>,
        payloads: Vec<Vec<u8>>,
    }

    /// Records read back: (time, payload).
    type Read = Vec<(u64, Vec<u8>)>;

    /// A recording of `n` records of varied lengths.
    fn recording(n: usize, seed: u64) -> Recording {
        let mut bytes = Vec::new();
        let mut payloads = Vec::new();
        let mut w = RecordWriter::new(&mut bytes, "damage", 0, serde_json::Map::new()).unwrap();
        let mut x = seed | 1;
        for i in 0..n {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let len = (x % 700) as usize;
            let p: Vec<u8> = (0..len).map(|k| (k as u64 ^ x) as u8).collect();
            w.write(if i % 3 == 0 { Stream::Mavlink } else { Stream::OculusTcp }, i as u64 * 1000, &p).unwrap();
            payloads.push(p);
        }
        drop(w);
        // Records are laid end to end after the header: walk back from the end.
        let mut spans = Vec::new();
        let mut end = bytes.len();
        for p in payloads.iter().rev() {
            let start = end - 20 - p.len();
            spans.push((start, end));
            end = start;
        }
        spans.reverse();
        Recording { bytes, spans, payloads }
    }

    fn read(bytes: &[u8]) -> (Read, RecordReader<&[u8]>) {
        let mut r = RecordReader::new(bytes, "damaged.oisrec");
        let mut out = Vec::new();
        while let Some(rec) = r.next_record().unwrap() {
            out.push((rec.t_ns, rec.payload));
        }
        (out, r)
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn flipped_bytes_lose_only_the_records_they_touch(
            seed in any::<u64>(),
            flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..6),
        ) {
            let Recording { mut bytes, spans, payloads } = recording(60, seed);
            let first = spans[0].0;
            let mut touched = std::collections::BTreeSet::new();
            for (at, mask) in &flips {
                let pos = first + at.index(bytes.len() - first);
                bytes[pos] ^= mask;
                touched.insert(spans.iter().position(|(s, e)| (*s..*e).contains(&pos)).unwrap());
            }
            let (got, r) = read(&bytes);
            let kept: Read = (0..payloads.len())
                .filter(|i| !touched.contains(i))
                .map(|i| (i as u64 * 1000, payloads[i].clone()))
                .collect();
            // Every untouched record comes back, in order; nothing is invented.
            let mut it = got.iter();
            for k in &kept {
                prop_assert!(it.any(|g| g == k), "record at t {} lost; touched {touched:?}", k.0);
            }
            prop_assert!(got.iter().all(|g| payloads[(g.0 / 1000) as usize] == g.1));
            let skipped: u64 = r.damage().iter().map(|d| d.bytes).sum();
            prop_assert!(skipped > 0 || got.len() == payloads.len());
        }
    }

    #[test]
    fn a_cut_off_tail_is_still_the_end_and_not_damage() {
        let Recording { bytes, spans, .. } = recording(20, 7);
        let cut = spans[19].0 + 25;
        let (got, r) = read(&bytes[..cut]);
        assert_eq!(got.len(), 19);
        assert!(r.damage().is_empty(), "{:?}", r.damage());
        assert_eq!(r.truncated_tail, Some(spans[19].0 as u64));
    }

    #[test]
    fn a_length_made_huge_by_the_damage_loses_one_record() {
        let Recording { mut bytes, spans, .. } = recording(20, 9);
        // Record 5's length field: its top byte set, a length of about 16 MiB the file never holds.
        bytes[spans[5].0 + 15] = 0x01;
        let (got, r) = read(&bytes);
        assert_eq!(got.len(), 19, "{:?}", r.damage());
        assert_eq!(r.damage()[0].offset, spans[5].0 as u64);
        assert!(r.truncated_tail.is_none());
    }
}
