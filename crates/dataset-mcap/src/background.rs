//! [`BackgroundWriter`]: a [`BagWriter`] on its own thread, so that encoding and compressing a
//! frame overlaps with producing the next one (a simulator, a converter).

use std::io::{Seek, Write};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use dataset::Frame;

use crate::error::WriteError;
use crate::ssil_msgs::ExpertLabel;
use crate::writer::{BagWriter, WriterConfig};

/// Frames waiting for the writing thread at most: bounds memory (a frame of a 32 × 1024 sweep
/// and a small camera image is ~0.7 MB) while letting one frame be encoded as the next is made.
const QUEUE_FRAMES: usize = 2;

type Job = (Frame, Option<ExpertLabel>);

/// Records frames like [`BagWriter`], on a thread of its own.
///
/// The bag's bytes are the same as [`BagWriter`]'s for the same frames and config. An error of
/// frame `k` (a check of [`BagWriter::write_frame`] or the sink) surfaces from a later
/// [`Self::write_frame`] or from [`Self::finish`]; once it has, nothing more is written.
pub struct BackgroundWriter<W: Write + Seek + Send + 'static> {
    queue: Option<SyncSender<Job>>,
    /// `None` once joined: after that every call fails with [`WriteError::WriterStopped`].
    thread: Option<JoinHandle<Result<BagWriter<W>, WriteError>>>,
}

fn run<W: Write + Seek>(mut writer: BagWriter<W>, jobs: &Receiver<Job>) -> Result<BagWriter<W>, WriteError> {
    while let Ok((frame, label)) = jobs.recv() {
        writer.write_frame(&frame, label.as_ref())?;
    }
    Ok(writer)
}

impl<W: Write + Seek + Send + 'static> BackgroundWriter<W> {
    /// Starts a bag in `sink` and the thread that writes it.
    ///
    /// # Errors
    /// The sink fails while the MCAP header is written, or no thread can be started.
    pub fn new(sink: W, config: WriterConfig) -> Result<Self, WriteError> {
        let writer = BagWriter::new(sink, config)?;
        let (queue, jobs) = sync_channel::<Job>(QUEUE_FRAMES);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || run(writer, &jobs))
            .map_err(|source| WriteError::Thread { source })?;
        Ok(Self {
            queue: Some(queue),
            thread: Some(thread),
        })
    }

    /// Hands one frame (and, if given, the expert's label for it) to the writing thread; waits
    /// only while two frames are already queued.
    ///
    /// # Errors
    /// The first error of an earlier frame, see the type's documentation; after it, every call
    /// fails with [`WriteError::WriterStopped`].
    pub fn write_frame(&mut self, frame: Frame, label: Option<ExpertLabel>) -> Result<(), WriteError> {
        let Some(queue) = &self.queue else {
            return Err(WriteError::WriterStopped);
        };
        if queue.send((frame, label)).is_ok() {
            return Ok(());
        }
        // The thread has stopped: it can only have stopped on an error.
        self.queue = None;
        match self.join()? {
            Ok(_) => Err(WriteError::WriterStopped),
            Err(e) => Err(e),
        }
    }

    /// Writes what is queued, then the summary, and returns the sink.
    ///
    /// # Errors
    /// The first error of any frame, or of the summary.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.queue = None; // the thread's `recv` ends once the queue is drained
        self.join()??.finish()
    }

    /// Waits for the writing thread (once).
    fn join(&mut self) -> Result<Result<BagWriter<W>, WriteError>, WriteError> {
        let Some(thread) = self.thread.take() else {
            return Err(WriteError::WriterStopped);
        };
        thread.join().map_err(|_| WriteError::WriterPanicked)
    }
}

impl<W: Write + Seek + Send + 'static> Drop for BackgroundWriter<W> {
    /// Stops the thread after the queued frames; the bag is left unfinished (no summary), like
    /// a [`BagWriter`] dropped without [`BagWriter::finish`].
    fn drop(&mut self) {
        self.queue = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}
