//! The learned registration's pipeline end to end: `oislam dataset` writes samples, the
//! training script trains a tiny model on them (`--quick`) and exports it to ONNX, and `ort` in
//! Rust gives what Python onnxruntime gives on the same inputs. Skipped when python3 cannot
//! import the training stack or the ONNX Runtime library is absent.

mod common;

use oislam::overhead::network::{NetworkConfig, NetworkError, SyntheticImageNetwork, find_model, find_onnxruntime};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The data of an NPY file (version 1, C order) as bytes, with its dtype and shape.
fn read_npy(path: &Path) -> (String, Vec<usize>, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..6], b"\x93NUMPY", "{}", path.display());
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    let field = |key: &str| {
        let at = header.find(key).unwrap() + key.len();
        header[at..].trim_start_matches([' ', ':', '\'']).to_string()
    };
    let descr = field("'descr'");
    let descr = descr[..descr.find('\'').unwrap()].to_string();
    let shape = field("'shape'");
    let shape: Vec<usize> = shape[1..shape.find(')').unwrap()]
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse().unwrap())
        .collect();
    (descr, shape, bytes[10 + len..].to_vec())
}

fn python_has(modules: &str) -> bool {
    Command::new("python3").args(["-c", &format!("import {modules}")]).output().is_ok_and(|o| o.status.success())
}

fn oislam(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_oislam")).args(args).output().unwrap();
    assert!(out.status.success(), "oislam {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_quickly_trained_model_gives_the_same_output_in_ort_as_in_python_onnxruntime() {
    if !python_has("torch, onnx, onnxruntime, numpy") {
        eprintln!("SKIPPED: python3 cannot import torch, onnx and onnxruntime (.ci/setup test installs them)");
        return;
    }
    if let Err(e) = find_onnxruntime() {
        eprintln!("SKIPPED: {e}");
        return;
    }
    let dir = common::scratch_dir("network");
    let (train, val, model) = (dir.join("train"), dir.join("val"), dir.join("model"));
    let arg = |p: &PathBuf| p.display().to_string();
    oislam(&["dataset", "--world", "train-pier", "--samples", "96", "--seed", "5", "--out", &arg(&train)]);
    oislam(&["dataset", "--world", "val-marina", "--samples", "16", "--seed", "6", "--out", &arg(&val)]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/train/train.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(["--quick", "--train", &arg(&train), "--val", &arg(&val), "--out", &arg(&model)])
        .output()
        .unwrap();
    assert!(out.status.success(), "train.py --quick: {}", String::from_utf8_lossy(&out.stderr));

    let network = SyntheticImageNetwork::load(&model.join("oislam-unet.onnx"), 2).unwrap();
    let (descr, shape, inputs) = read_npy(&model.join("reference_inputs.npy"));
    assert_eq!((descr.as_str(), &shape[1..]), ("|u1", &[2, 128, 256][..]));
    let (descr, out_shape, outputs) = read_npy(&model.join("reference_outputs.npy"));
    assert_eq!((descr.as_str(), &out_shape[..]), ("<f4", &shape[..]));
    let expected: Vec<f32> = outputs.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let ours = network.run(inputs.iter().map(|&v| v as f32).collect(), shape[0]).unwrap();
    let worst = ours.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    eprintln!("ort against Python onnxruntime over {} values: largest difference {worst:e}", ours.len());
    assert_eq!(ours.len(), expected.len());
    assert!(worst <= 1e-4, "{worst}");
    // A softmax: two channels summing to one in every cell.
    let cells = 128 * 256;
    for s in 0..shape[0] {
        let o = &ours[s * 2 * cells..(s + 1) * 2 * cells];
        assert!((0..cells).all(|i| (o[i] + o[cells + i] - 1.0).abs() < 1e-4));
    }
    // A batch of one gives what the batch gave.
    let first = network.run(inputs[..2 * cells].iter().map(|&v| v as f32).collect(), 1).unwrap();
    assert!(first.iter().zip(&ours).all(|(a, b)| (a - b).abs() <= 1e-5));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_configured_model_that_is_not_there_is_named_in_the_error() {
    let config = NetworkConfig { model: Some("no/such/model.onnx".into()), ..NetworkConfig::default() };
    match find_model(&config) {
        Err(e @ NetworkError::ModelMissing { .. }) => assert!(e.to_string().contains("no/such/model.onnx"), "{e}"),
        other => panic!("{other:?}"),
    }
}
