//! File helpers (reading with the path in the error, writing atomically) and the progress bar.

use std::path::Path;

use anyhow::Context as _;

/// Reads a UTF-8 text file; the error names the path.
pub fn read_text(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    String::from_utf8(bytes).map_err(|e| {
        anyhow::anyhow!(
            "{}: not UTF-8 text (byte {})",
            path.display(),
            e.utf8_error().valid_up_to()
        )
    })
}

/// Writes `bytes` to `path` atomically through [`atomic_file::write`]: into a temporary file
/// beside it (created exclusively under a random name, so processes on several machines writing
/// into one shared directory (`--shard`) never share one), synced to disk, then renamed over it
/// and the directory synced, so a reader never sees a half-written file, an interrupted run
/// leaves the old one intact, and a crash after the rename keeps the new content. The error
/// names the path and the step that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(atomic_file::write(path, bytes)?)
}

/// The bars of every stage running at once (the pipeline runs several with `--jobs`).
pub fn progress() -> &'static indicatif::MultiProgress {
    static BARS: std::sync::OnceLock<indicatif::MultiProgress> = std::sync::OnceLock::new();
    BARS.get_or_init(indicatif::MultiProgress::new)
}

/// Prints a line on stderr above the progress bars.
pub fn say_line(line: &str) {
    progress().suspend(|| {
        #[allow(clippy::print_stderr)]
        {
            eprintln!("{line}");
        }
    });
}

/// The progress bar of long commands: `{prefix} [bar] pos/len unit, rate, eta` on stderr
/// (hidden when stderr is not a terminal), drawn with the others running at once.
pub fn progress_bar(len: usize, unit: &str, prefix: String) -> indicatif::ProgressBar {
    let template = format!("{{prefix}} [{{bar:40}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}}");
    let bar = indicatif::ProgressBar::new(len as u64).with_style(
        indicatif::ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(prefix);
    progress().add(bar)
}
