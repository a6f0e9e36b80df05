//! Atomic file writes: the one way the workspace puts a file in place.
//!
//! [`AtomicFile::create`] opens a temporary file beside the target (`.{name}.XXXXXX.tmp` in the
//! same directory, so the rename never crosses file systems), created exclusively (`O_EXCL`)
//! under a random name, so processes on several machines writing into one shared directory never
//! share one. [`AtomicFile::commit`] flushes it, syncs it to disk, renames it over the target and
//! then syncs the directory (best effort: some file systems refuse to open a directory), so a
//! reader sees the old file or the whole new one, never a half file, and a crash after the
//! commit keeps the new content. Dropping an [`AtomicFile`] without committing removes the
//! temporary file and leaves the old file untouched. [`write()`] does all of it for bytes in
//! memory.
//!
//! What it does not do: it buffers nothing (every [`Write::write`] goes to the file; wrap it in
//! a [`std::io::BufWriter`] for many small writes), it locks nothing (of several processes
//! committing the same path at once, the last rename wins, each leaving a complete file), it
//! keeps no permissions or owner of the old file (the new one gets those of
//! [`std::fs::File::create`]: `0o666` less the umask on Unix), and it removes no temporary file
//! left behind by a process that was killed (a later writer never reuses its name).

use std::ffi::OsString;
use std::fmt;
use std::io::{self, IoSlice, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use tempfile::NamedTempFile;

/// The step of an atomic write that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Step {
    /// Creating the target's missing parent directories.
    CreateDir,
    /// Creating the temporary file beside the target (or a target without a file name).
    Create,
    /// Writing the bytes (by [`write()`]; an [`AtomicFile`]'s own writes return plain
    /// [`io::Error`]s).
    Write,
    /// Flushing the file or syncing it to disk.
    Sync,
    /// Renaming the temporary file over the target.
    Rename,
}

impl fmt::Display for Step {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::CreateDir => "create its directory",
            Self::Create => "create a temporary file beside it",
            Self::Write => "write",
            Self::Sync => "sync to disk",
            Self::Rename => "move into place",
        })
    }
}

/// An atomic write that failed: the target path, the step and the IO error.
///
/// Its message is `path: cannot <step>`; the [`io::Error`] is its
/// [`source`](std::error::Error::source) (printed by error reporters that follow the chain,
/// such as anyhow's `{:#}`).
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot {step}", path.display())]
pub struct Error {
    path: PathBuf,
    step: Step,
    #[source]
    source: io::Error,
}

impl Error {
    fn new(path: &Path, step: Step, source: io::Error) -> Self {
        Self {
            path: path.to_path_buf(),
            step,
            source,
        }
    }

    /// The file that was to be written (the target, not the temporary file).
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The step that failed.
    #[must_use]
    pub const fn step(&self) -> Step {
        self.step
    }

    /// The IO error of the failed step.
    #[must_use]
    pub const fn io_error(&self) -> &io::Error {
        &self.source
    }

    /// The target path and the IO error, for an error type of the caller's that has a
    /// path and an [`io::Error`].
    #[must_use]
    pub fn into_parts(self) -> (PathBuf, io::Error) {
        (self.path, self.source)
    }
}

/// A file being written to a temporary file beside `path`, put in place by
/// [`commit`](Self::commit); see the crate documentation.
///
/// Unbuffered: [`Write`] and [`Seek`] go straight to the temporary file.
#[derive(Debug)]
pub struct AtomicFile {
    file: NamedTempFile,
    path: PathBuf,
}

/// The directory a relative or absolute `path` lives in (`.` for a bare file name).
fn directory(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or_else(|| Path::new("."))
}

impl AtomicFile {
    /// Starts writing `path`: creates its missing parent directories and an empty temporary
    /// file beside it. Nothing at `path` changes until [`commit`](Self::commit).
    ///
    /// # Errors
    /// [`Step::CreateDir`] when a parent directory cannot be created (a parent is a regular
    /// file, say), [`Step::Create`] when the temporary file cannot be, or `path` has no file
    /// name.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, Error> {
        let path = path.as_ref();
        let name = path.file_name().ok_or_else(|| {
            Error::new(
                path,
                Step::Create,
                io::Error::new(io::ErrorKind::InvalidInput, "the path names no file"),
            )
        })?;
        let dir = directory(path);
        std::fs::create_dir_all(dir).map_err(|e| Error::new(path, Step::CreateDir, e))?;
        let mut prefix = OsString::from(".");
        prefix.push(name);
        prefix.push(".");
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(".tmp");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            // What `File::create` gives (less the umask), not tempfile's private `0o600`.
            builder.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let file = builder
            .tempfile_in(dir)
            .map_err(|e| Error::new(path, Step::Create, e))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
        })
    }

    /// The file this one will replace.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes the written bytes, syncs them to disk, renames the temporary file over the
    /// target and syncs its directory (best effort).
    ///
    /// # Errors
    /// [`Step::Sync`] or [`Step::Rename`]; the temporary file is removed then, and the old file
    /// at the target is left as it was.
    pub fn commit(mut self) -> Result<(), Error> {
        let path = self.path;
        self.file
            .flush()
            .and_then(|()| self.file.as_file().sync_all())
            .map_err(|e| Error::new(&path, Step::Sync, e))?;
        // On failure the returned temporary file is dropped, which removes it.
        self.file
            .persist(&path)
            .map_err(|e| Error::new(&path, Step::Rename, e.error))?;
        // The rename itself is durable once the directory is synced; some file systems
        // refuse to open a directory for it.
        if let Ok(dir) = std::fs::File::open(directory(&path)) {
            let _ = dir.sync_all();
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.write(buf)
    }

    fn write_vectored(&mut self, bufs: &[IoSlice<'_>]) -> io::Result<usize> {
        self.file.write_vectored(bufs)
    }

    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.file.write_all(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

/// Writes `bytes` to `path` atomically: [`AtomicFile::create`], the bytes, and
/// [`AtomicFile::commit`].
///
/// # Errors
/// Any step's, see [`Step`]; on an error the old file at `path` is left as it was and no
/// temporary file remains.
pub fn write(path: impl AsRef<Path>, bytes: &[u8]) -> Result<(), Error> {
    let path = path.as_ref();
    let mut file = AtomicFile::create(path)?;
    file.write_all(bytes)
        .map_err(|e| Error::new(path, Step::Write, e))?;
    file.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_directory_of_a_bare_name_is_the_current_one() {
        assert_eq!(directory(Path::new("a.json")), Path::new("."));
        assert_eq!(directory(Path::new("d/a.json")), Path::new("d"));
        assert_eq!(directory(Path::new("/a.json")), Path::new("/"));
    }

    #[test]
    fn a_path_without_a_file_name_is_refused_at_create() {
        let e = AtomicFile::create("..").expect_err("no file name");
        assert_eq!(e.step(), Step::Create);
        assert_eq!(e.path(), Path::new(".."));
        assert_eq!(e.io_error().kind(), io::ErrorKind::InvalidInput);
    }

    fn assert_send<T: Send>() {}

    #[test]
    fn an_atomic_file_can_move_to_a_writing_thread() {
        assert_send::<AtomicFile>();
        assert_send::<Error>();
    }
}
