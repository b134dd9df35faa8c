//! Files that record a run (flight logs, frame logs): created with `O_EXCL`, so a record is
//! never overwritten or shared by two runs, or given the next free name when the path is
//! only a default.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

/// Why a new record file could not be created (the caller names the file and its kind).
#[derive(Debug, thiserror::Error)]
pub enum NewFileError {
    /// A file is already at the path.
    #[error(
        "already exists: a log is never overwritten; give another path or move that file away"
    )]
    Exists,
    /// Every name from the default one to `last` is taken.
    #[error("no free name from it to {}", last.display())]
    NoFreeName {
        /// The last name tried.
        last: PathBuf,
    },
    /// The file system refused.
    #[error("{0}")]
    Io(#[source] std::io::Error),
}

/// Creates a new file at `path`; a file already there is never opened
/// ([`NewFileError::Exists`]).
pub fn create_new(path: &Path) -> Result<File, NewFileError> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => NewFileError::Exists,
            _ => NewFileError::Io(e),
        })
}

/// Highest `-N` suffix [`free_name`] and [`create_at_free_name`] try.
const MAX_SUFFIX: u32 = 9_999;

/// `path` itself, then `NAME-2.EXT`, `NAME-3.EXT`, ... (`NAME-2` without an extension).
fn candidates(path: &Path) -> impl Iterator<Item = PathBuf> + '_ {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path.extension().map(|e| e.to_string_lossy().into_owned());
    std::iter::once(path.to_path_buf()).chain((2..=MAX_SUFFIX).map(move |n| {
        let name = match &ext {
            Some(e) => format!("{stem}-{n}.{e}"),
            None => format!("{stem}-{n}"),
        };
        path.with_file_name(name)
    }))
}

fn no_free_name(path: &Path) -> NewFileError {
    NewFileError::NoFreeName {
        last: candidates(path).last().unwrap_or_default(),
    }
}

/// The first of `path`, `NAME-2.EXT`, `NAME-3.EXT`, ... that does not exist now, for a
/// launcher that hands the name to the process that writes it (which still refuses it if
/// another run took it meanwhile).
pub fn free_name(path: &Path) -> Result<PathBuf, NewFileError> {
    candidates(path)
        .find(|p| std::fs::symlink_metadata(p).is_err())
        .ok_or_else(|| no_free_name(path))
}

/// Creates the first free file of `path`, `NAME-2.EXT`, `NAME-3.EXT`, ... (each with
/// `O_EXCL`, so two runs never get the same) and returns it with its path.
pub fn create_at_free_name(path: &Path) -> Result<(File, PathBuf), NewFileError> {
    for p in candidates(path) {
        match create_new(&p) {
            Ok(f) => return Ok((f, p)),
            Err(NewFileError::Exists) => continue,
            Err(e) => return Err(e),
        }
    }
    Err(no_free_name(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("crossvs-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn an_existing_file_is_refused_and_kept() {
        let dir = scratch("exists");
        let path = dir.join("run.mcap");
        std::fs::write(&path, b"first flight").unwrap();
        assert!(matches!(create_new(&path), Err(NewFileError::Exists)));
        assert_eq!(std::fs::read(&path).unwrap(), b"first flight");
        let e = create_new(&dir.join("missing/run.mcap")).unwrap_err();
        assert!(matches!(e, NewFileError::Io(_)), "{e}");
    }

    #[test]
    fn free_names_count_up_and_keep_the_extension() {
        let dir = scratch("free");
        let path = dir.join("flight.mcap");
        let (_, first) = create_at_free_name(&path).unwrap();
        let (_, second) = create_at_free_name(&path).unwrap();
        assert_eq!((first, second), (path.clone(), dir.join("flight-2.mcap")));
        assert_eq!(free_name(&path).unwrap(), dir.join("flight-3.mcap"));
        let bare = dir.join("log");
        std::fs::write(&bare, b"").unwrap();
        assert_eq!(free_name(&bare).unwrap(), dir.join("log-2"));
    }
}
