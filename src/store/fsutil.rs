//! File-system primitives of the commit protocol: durable writes, exclusive publication
//! and atomic directory exchange.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::Path;

use super::{Result, StoreError};

/// Flushes a directory entry table to disk (after creating or renaming entries in it).
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(StoreError::io(dir))
}

/// Creates `path` with `bytes` if and only if it does not exist yet, atomically: readers
/// never see a partial file. Returns `Ok(false)` when `path` already exists.
pub fn create_exclusive(path: &Path, bytes: &[u8]) -> Result<bool> {
    let dir = path.parent().expect("a file path has a parent");
    let tmp = dir.join(format!(
        ".tmp-{}-{}",
        std::process::id(),
        path.file_name().unwrap_or_default().to_string_lossy()
    ));
    write_synced(&tmp, bytes)?;
    // link(2) fails if the target exists, which makes the publication exclusive.
    let linked = fs::hard_link(&tmp, path);
    let _ = fs::remove_file(&tmp);
    match linked {
        Ok(()) => {
            sync_dir(dir)?;
            Ok(true)
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(StoreError::Io {
            path: path.to_path_buf(),
            source: e,
        }),
    }
}

/// Writes `bytes` to `path` (replacing it) through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().expect("a file path has a parent");
    let tmp = dir.join(format!(
        ".tmp-{}-{}",
        std::process::id(),
        path.file_name().unwrap_or_default().to_string_lossy()
    ));
    write_synced(&tmp, bytes)?;
    fs::rename(&tmp, path).map_err(StoreError::io(path))?;
    sync_dir(dir)
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(path)
        .map_err(StoreError::io(path))?;
    let written = f.write_all(bytes).and_then(|()| f.sync_all());
    if written.is_err() {
        // A disk that filled up midway: no partial temporary file is left behind.
        let _ = fs::remove_file(path);
    }
    written.map_err(StoreError::io(path))
}

/// Atomically exchanges two existing directories (Linux `renameat2(RENAME_EXCHANGE)`).
/// Where the file system cannot, falls back to two renames, leaving a short window in
/// which `b` does not exist.
pub fn exchange_dirs(a: &Path, b: &Path) -> Result<()> {
    #[cfg(target_os = "linux")]
    {
        use std::ffi::CString;
        use std::os::unix::ffi::OsStrExt;
        let ca = CString::new(a.as_os_str().as_bytes()).expect("no NUL in paths");
        let cb = CString::new(b.as_os_str().as_bytes()).expect("no NUL in paths");
        // SAFETY: both are valid NUL-terminated paths; AT_FDCWD resolves them like open(2).
        let rc = unsafe {
            libc::syscall(
                libc::SYS_renameat2,
                libc::AT_FDCWD,
                ca.as_ptr(),
                libc::AT_FDCWD,
                cb.as_ptr(),
                libc::RENAME_EXCHANGE,
            )
        };
        if rc == 0 {
            return Ok(());
        }
        let err = std::io::Error::last_os_error();
        let unsupported = matches!(
            err.raw_os_error(),
            Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP)
        );
        if !unsupported {
            return Err(StoreError::Io {
                path: b.to_path_buf(),
                source: err,
            });
        }
    }
    let aside = b.with_extension("exchange-aside");
    fs::rename(b, &aside).map_err(StoreError::io(b))?;
    fs::rename(a, b).map_err(StoreError::io(a))?;
    fs::rename(&aside, a).map_err(StoreError::io(&aside))
}

/// Creates a directory and its parents.
pub fn create_dirs(dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(StoreError::io(dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exclusive_create_refuses_the_second_writer() {
        let dir = std::env::temp_dir().join(format!("mg-fsutil-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("x.json");
        assert!(create_exclusive(&p, b"one").unwrap());
        assert!(!create_exclusive(&p, b"two").unwrap());
        assert_eq!(fs::read(&p).unwrap(), b"one");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exchange_swaps_contents() {
        let dir = std::env::temp_dir().join(format!("mg-exchange-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let (a, b) = (dir.join("a"), dir.join("b"));
        fs::create_dir_all(&a).unwrap();
        fs::create_dir_all(&b).unwrap();
        fs::write(a.join("new"), b"").unwrap();
        fs::write(b.join("old"), b"").unwrap();
        exchange_dirs(&a, &b).unwrap();
        assert!(b.join("new").exists() && a.join("old").exists());
        fs::remove_dir_all(&dir).unwrap();
    }
}
