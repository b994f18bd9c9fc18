//! The binary on bad input: a clear message and a non-zero exit, never a panic.

mod common;

use std::process::Command;

fn oislam(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_oislam")).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("panicked"), "{args:?} panicked: {text}");
    (out.status.success(), text)
}

#[test]
fn bad_arguments_and_files_give_clear_errors() {
    let dir = common::scratch_dir("cli");
    let out = dir.join("o");
    let out = out.to_str().unwrap();
    let (ok, text) = oislam(&["sim", "--world", "atlantis", "--out", out]);
    assert!(!ok && text.contains("atlantis") && text.contains("val-marina"), "{text}");
    let (ok, text) = oislam(&["sim", "--trajectory", "zigzag", "--out", out]);
    assert!(!ok && text.contains("zigzag") && text.contains("fly-through-lr"), "{text}");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "format = \"oislam-world\"\nversion = 1\nname = \"b\"\n[georef]\nlatitude_deg = 95.0\nlongitude_deg = 0.0\n[extent]\nmin = [0.0, 0.0]\nmax = [10.0, 10.0]\n[seafloor]\nkind = \"flat\"\ndepth_m = 5.0\n").unwrap();
    let (ok, text) = oislam(&["world", "show", bad.to_str().unwrap(), "--out", out]);
    assert!(!ok && text.contains("bad.toml") && text.contains("georef"), "{text}");
    let rec = dir.join("junk.oisrec");
    std::fs::write(&rec, b"OISLAMREC\0garbage").unwrap();
    let (ok, text) = oislam(&["record", rec.to_str().unwrap()]);
    assert!(!ok && text.contains("junk.oisrec"), "{text}");
    let (ok, text) = oislam(&["slam", rec.to_str().unwrap(), "--no-oi", "--out", out]);
    assert!(!ok && text.contains("junk.oisrec"), "{text}");
    let (ok, text) = oislam(&["slam", rec.to_str().unwrap(), "--out", out]);
    assert!(!ok && text.contains("--no-oi"), "{text}");
    let tum = dir.join("a.tum");
    std::fs::write(&tum, "1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n").unwrap();
    let far = dir.join("b.tum");
    std::fs::write(&far, "100.0 0 0 0 0 0 0 1\n").unwrap();
    let (ok, text) = oislam(&["eval", tum.to_str().unwrap(), far.to_str().unwrap()]);
    assert!(!ok && text.contains("time span"), "{text}");
    let (ok, text) = oislam(&["sim", "--image-resolution", "0", "--out", out]);
    assert!(!ok && text.contains("image-resolution"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}
