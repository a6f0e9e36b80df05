//! Folders of numbered files (`000042.bin`, `7.pcd`): the name rule shared by the KITTI and PCD
//! readers. The caller lists the folder; this module only reads the names.

use std::path::PathBuf;

/// Why a folder's names do not number its files.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NumberedFileError {
    /// A file with the extension whose stem is not all ASCII digits.
    #[error("{}: not a number", path.display())]
    Name {
        /// The file.
        path: PathBuf,
    },
    /// Two files with the same number (`7.pcd` and `007.pcd`).
    #[error("{} and {} have the same number", first.display(), second.display())]
    Duplicate {
        /// The first file, in order of the sorted names.
        first: PathBuf,
        /// The second.
        second: PathBuf,
    },
}

/// The paths with `extension` (without the dot; others are ignored) and their numbers, sorted
/// by number: each stem must be ASCII digits (leading zeros allowed) that fit a `u64`, and no
/// two files may share a number.
///
/// # Errors
/// [`NumberedFileError::Name`] for a stem that is no number, [`NumberedFileError::Duplicate`]
/// for two files of one number.
pub fn numbered_files(
    paths: impl IntoIterator<Item = PathBuf>,
    extension: &str,
) -> Result<Vec<(u64, PathBuf)>, NumberedFileError> {
    let mut files = Vec::new();
    for path in paths {
        if path.extension().and_then(|e| e.to_str()) != Some(extension) {
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let number = (!stem.is_empty() && stem.bytes().all(|b| b.is_ascii_digit()))
            .then(|| stem.parse::<u64>().ok())
            .flatten();
        match number {
            Some(n) => files.push((n, path)),
            None => return Err(NumberedFileError::Name { path }),
        }
    }
    files.sort();
    if let Some(w) = files.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(NumberedFileError::Duplicate {
            first: w[0].1.clone(),
            second: w[1].1.clone(),
        });
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(names: &[&str]) -> Vec<PathBuf> {
        names.iter().map(|n| PathBuf::from("d").join(n)).collect()
    }

    #[test]
    fn numbers_sort_numerically_other_extensions_are_ignored_and_bad_names_are_named() {
        let got = numbered_files(paths(&["10.pcd", "2.pcd", "notes.txt", "0002x.bin"]), "pcd");
        assert_eq!(
            got,
            Ok(vec![
                (2, PathBuf::from("d/2.pcd")),
                (10, PathBuf::from("d/10.pcd"))
            ])
        );
        assert_eq!(
            numbered_files(paths(&["1.pcd", "a1.pcd"]), "pcd"),
            Err(NumberedFileError::Name {
                path: PathBuf::from("d/a1.pcd")
            })
        );
        assert!(matches!(
            numbered_files(paths(&["-1.bin"]), "bin"),
            Err(NumberedFileError::Name { .. })
        ));
        assert!(matches!(
            numbered_files(paths(&["99999999999999999999999.bin"]), "bin"),
            Err(NumberedFileError::Name { .. })
        ));
        assert_eq!(
            numbered_files(paths(&["007.pcd", "7.pcd"]), "pcd"),
            Err(NumberedFileError::Duplicate {
                first: PathBuf::from("d/007.pcd"),
                second: PathBuf::from("d/7.pcd")
            })
        );
        assert_eq!(numbered_files(Vec::new(), "pcd"), Ok(vec![]));
    }
}
