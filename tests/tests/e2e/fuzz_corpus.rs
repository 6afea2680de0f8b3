//! Replays every file of the fuzzing corpora (`fuzz/corpus/TARGET/`, kept minimised in the
//! repository) through the very checks the fuzz targets run (`fuzz/src/lib.rs`, included
//! here), on stable and without a fuzzer: CI catches a regression on any input the fuzzer
//! ever found interesting. The checks assert that nothing panics, that errors come back as
//! values, and the properties listed in `fuzz/src/lib.rs`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../../fuzz/src/lib.rs"]
mod checks;

use std::path::Path;

fn replay(target: &str, check: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("corpus entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no corpus", dir.display());
    let mut failed = Vec::new();
    for path in &files {
        let bytes = std::fs::read(path).expect("corpus file");
        if std::panic::catch_unwind(|| check(&bytes)).is_err() {
            failed.push(path.display().to_string());
        }
    }
    assert!(
        failed.is_empty(),
        "{target}: {} of {} corpus files fail: {failed:?}",
        failed.len(),
        files.len()
    );
}

#[test]
fn wire_decoder_corpus() {
    replay("wire_decoder", checks::wire_decoder);
}

#[test]
fn datagram_decode_corpus() {
    replay("datagram_decode", checks::datagram_decode);
}

#[test]
fn bvh_parse_corpus() {
    replay("bvh_parse", checks::bvh_parse);
}

#[test]
fn rawlog_decode_corpus() {
    replay("rawlog_decode", checks::rawlog_decode);
}

#[test]
fn calibration_json_corpus() {
    replay("calibration_json", checks::calibration_json);
}

/// The splitting of fuzz input into chunks covers every byte once.
#[test]
fn chunking_covers_every_byte() {
    for data in [&b""[..], b"\x00", b"\x03\x01\x02\x03abcdefgh", b"\x0f"] {
        let (lens, bytes) = checks::chunking(data);
        let total: usize = checks::pieces(bytes, &lens).map(<[u8]>::len).sum();
        assert_eq!(total, bytes.len());
    }
}
