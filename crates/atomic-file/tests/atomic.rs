//! Atomic writes on a real file system: round trips, replacement, abandoned writes, errors and
//! writers racing for one path.

#![allow(missing_docs, reason = "test")]

use std::io::{Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use atomic_file::{AtomicFile, Step};

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("list the directory")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn bytes_written_are_read_back_and_nothing_else_is_left() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("out.json");
    atomic_file::write(&path, b"{\"a\": 1}\n").expect("writes");
    assert_eq!(std::fs::read(&path).expect("reads"), b"{\"a\": 1}\n");
    assert_eq!(names(dir.path()), ["out.json"]);
}

#[test]
fn missing_parent_directories_are_created() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("a/b/c.bin");
    atomic_file::write(&path, &[1, 2, 3]).expect("writes");
    assert_eq!(std::fs::read(&path).expect("reads"), [1, 2, 3]);
    assert_eq!(names(&dir.path().join("a/b")), ["c.bin"]);
}

#[test]
fn a_second_write_replaces_the_content() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("model.safetensors");
    atomic_file::write(&path, b"the first, longer content").expect("first");
    atomic_file::write(&path, b"second").expect("second");
    assert_eq!(std::fs::read(&path).expect("reads"), b"second");
    assert_eq!(names(dir.path()), ["model.safetensors"]);
}

#[test]
fn streamed_writes_and_seeks_reach_the_file_only_on_commit() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("bag.mcap");
    let mut file = AtomicFile::create(&path).expect("creates");
    assert_eq!(file.path(), path);
    file.write_all(b"header ....").expect("write");
    file.write_all(b" body").expect("write");
    // A writer that goes back to fill in a header (as the MCAP writer does).
    let end = file.stream_position().expect("position");
    file.seek(SeekFrom::Start(7)).expect("seek");
    file.write_all(b"1234").expect("write");
    file.seek(SeekFrom::Start(end)).expect("seek");
    file.write_all(b".").expect("write");
    assert!(!path.exists(), "nothing at the target before the commit");
    let mut stray = names(dir.path());
    assert_eq!(stray.len(), 1, "{stray:?}");
    let tmp = stray.pop().expect("one");
    assert!(tmp.starts_with(".bag.mcap.") && tmp.ends_with(".tmp"), "{tmp}");
    file.commit().expect("commits");
    assert_eq!(std::fs::read(&path).expect("reads"), b"header 1234 body.");
    assert_eq!(names(dir.path()), ["bag.mcap"]);
}

#[test]
fn dropping_an_uncommitted_file_keeps_the_old_content_and_leaves_no_stray_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("stage.json");
    atomic_file::write(&path, b"old").expect("writes");
    {
        let mut file = AtomicFile::create(&path).expect("creates");
        file.write_all(b"new, never committed").expect("write");
        file.flush().expect("flush");
        assert_eq!(
            names(dir.path()).len(),
            2,
            "the temporary file is beside the target"
        );
    }
    assert_eq!(std::fs::read(&path).expect("reads"), b"old");
    assert_eq!(names(dir.path()), ["stage.json"]);
    // Without an old file, nothing at all is left.
    drop(AtomicFile::create(dir.path().join("never.json")).expect("creates"));
    assert_eq!(names(dir.path()), ["stage.json"]);
}

#[test]
fn an_error_names_the_path_and_the_step_and_keeps_the_io_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let plain = dir.path().join("plain");
    std::fs::write(&plain, b"a regular file").expect("writes");
    let path = plain.join("out.json");
    let e = atomic_file::write(&path, b"x").expect_err("its parent is a file");
    assert_eq!(e.path(), path);
    assert_eq!(e.step(), Step::CreateDir);
    let message = e.to_string();
    assert!(message.starts_with(&path.display().to_string()), "{message}");
    assert!(message.contains("cannot create its directory"), "{message}");
    let source = std::error::Error::source(&e).expect("the IO error is the source");
    assert_eq!(source.to_string(), e.io_error().to_string());
    let (p, io) = e.into_parts();
    assert_eq!(p, path);
    assert_eq!(
        io.kind(),
        std::fs::create_dir_all(&plain).expect_err("a file").kind()
    );
    assert_eq!(std::fs::read(&plain).expect("reads"), b"a regular file");
    assert_eq!(names(dir.path()), ["plain"]);
}

#[test]
fn renaming_onto_a_directory_fails_at_the_rename_and_cleans_up() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("taken");
    std::fs::create_dir(&path).expect("mkdir");
    std::fs::write(path.join("inside"), b"kept").expect("writes");
    let e = atomic_file::write(&path, b"x").expect_err("a directory is in the way");
    assert_eq!(e.step(), Step::Rename);
    assert_eq!(e.path(), path);
    assert_eq!(names(dir.path()), ["taken"]);
    assert_eq!(std::fs::read(path.join("inside")).expect("reads"), b"kept");
}

#[cfg(unix)]
#[test]
fn the_file_gets_the_permissions_of_file_create() {
    use std::os::unix::fs::PermissionsExt as _;
    let dir = tempfile::tempdir().expect("temp dir");
    let reference = dir.path().join("reference");
    std::fs::File::create(&reference).expect("creates");
    let path = dir.path().join("atomic");
    atomic_file::write(&path, b"x").expect("writes");
    let mode = |p: &Path| std::fs::metadata(p).expect("metadata").permissions().mode() & 0o777;
    assert_eq!(mode(&path), mode(&reference));
}

#[test]
fn concurrent_writers_leave_exactly_one_complete_content() {
    const WRITERS: usize = 8;
    const ROUNDS: usize = 10;
    const LEN: usize = 256 * 1024;
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("shared.bin");
    let content = |w: usize| -> Vec<u8> {
        let byte = u8::try_from(w + 1).expect("few writers");
        vec![byte; LEN]
    };
    let contents: Vec<Vec<u8>> = (0..WRITERS).map(content).collect();
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        // A reader that must only ever see a complete content (or no file yet).
        let reader = s.spawn(|| {
            let mut reads = 0usize;
            while !done.load(Ordering::Relaxed) {
                match std::fs::read(&path) {
                    Ok(bytes) => {
                        assert!(
                            contents.contains(&bytes),
                            "a read saw {} bytes of a half file",
                            bytes.len()
                        );
                        reads += 1;
                    }
                    Err(e) => assert_eq!(e.kind(), std::io::ErrorKind::NotFound, "{e}"),
                }
            }
            reads
        });
        let writers: Vec<_> = contents
            .iter()
            .map(|bytes| {
                let path = &path;
                s.spawn(move || {
                    for _ in 0..ROUNDS {
                        // Streamed in pieces, so that the writers' bytes interleave in time.
                        let mut file = AtomicFile::create(path).expect("creates");
                        for piece in bytes.chunks(4096) {
                            file.write_all(piece).expect("write");
                        }
                        file.commit().expect("commits");
                    }
                })
            })
            .collect();
        for w in writers {
            w.join().expect("writer");
        }
        done.store(true, Ordering::Relaxed);
        reader.join().expect("reader");
    });
    let last = std::fs::read(&path).expect("reads");
    assert!(contents.contains(&last), "{} bytes", last.len());
    assert_eq!(names(dir.path()), ["shared.bin"]);
}
