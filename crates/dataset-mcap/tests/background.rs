//! `BackgroundWriter`: the same bytes as `BagWriter`, and errors of an earlier frame surface
//! from a later call without losing or reordering frames.

mod common;

use std::io::{Cursor, Seek, SeekFrom, Write};

use common::{labels, run, write_mem};
use dataset_mcap::{BackgroundWriter, BagSummary, Chunking, WriteError, WriterConfig};

#[test]
fn writes_the_same_bytes_as_the_bag_writer() {
    let frames = run(7);
    let labels = labels(7);
    for chunking in [Chunking::Zstd, Chunking::Lz4, Chunking::Unchunked] {
        let config = WriterConfig {
            chunking,
            chunk_size_bytes: 4096,
            ..WriterConfig::default()
        };
        let direct = write_mem(&frames, &labels, &config);
        let mut w = BackgroundWriter::new(Cursor::new(Vec::new()), config.clone()).expect("writer");
        for (f, l) in frames.iter().zip(&labels) {
            w.write_frame(f.clone(), *l).expect("frame");
        }
        let threaded = w.finish().expect("finish").into_inner();
        assert_eq!(threaded, direct, "{chunking:?}");
        let summary = BagSummary::from_bytes("run.mcap", threaded).expect("summary");
        assert_eq!(summary.count("/lidar/points"), 7);
    }
}

#[test]
fn an_earlier_frames_error_surfaces_later_and_stops_the_writer() {
    let mut frames = run(6);
    frames[3].timestamp = frames[2].timestamp; // frame 3 does not advance the time
    let mut w = BackgroundWriter::new(Cursor::new(Vec::new()), WriterConfig::default()).expect("writer");
    let mut first_error = None;
    for f in frames {
        if let Err(e) = w.write_frame(f, None) {
            first_error = Some(e);
            break;
        }
    }
    // Either a later write_frame or finish reports frame 3, never a later frame.
    let e = match first_error {
        Some(e) => {
            assert!(matches!(
                w.write_frame(run(1).remove(0), None),
                Err(WriteError::WriterStopped)
            ));
            e
        }
        None => w.finish().expect_err("frame 3 is refused"),
    };
    assert!(matches!(e, WriteError::NonIncreasingTime { index: 3, .. }), "{e}");
}

/// A sink that fails once it holds more than `limit` bytes.
#[derive(Debug)]
struct Full {
    inner: Cursor<Vec<u8>>,
    limit: usize,
}

impl Write for Full {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.inner.get_ref().len() + buf.len() > self.limit {
            return Err(std::io::Error::other("disk full"));
        }
        self.inner.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Full {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn a_failing_sink_is_reported() {
    let frames = run(20);
    let config = WriterConfig {
        chunk_size_bytes: 1024,
        ..WriterConfig::default()
    };
    let sink = Full {
        inner: Cursor::new(Vec::new()),
        limit: 4096,
    };
    let mut w = BackgroundWriter::new(sink, config).expect("writer");
    let mut failed = false;
    for f in frames {
        if let Err(e) = w.write_frame(f, None) {
            assert!(e.to_string().contains("disk full"), "{e}");
            failed = true;
            break;
        }
    }
    if !failed {
        let e = w.finish().expect_err("the sink is full");
        assert!(e.to_string().contains("disk full"), "{e}");
    }
}
