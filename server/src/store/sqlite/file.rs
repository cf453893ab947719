//! The database file the server opened, and whether it is still there
//! (docs/reliability.md, "Database identity"): the device and inode of the file
//! are recorded when it is opened, and [`check`] compares them with the file
//! now at the path. A deleted, moved or replaced file (or an unmounted
//! volume) fails the check, so that `/healthz`, writes and the job workers
//! fail loudly instead of writing into a file nobody will ever read again.
//!
//! Also [`free_bytes`], the space left on the database's file system, and
//! [`check_usable`], the start-up check that an existing file can be written
//! (docs/reliability.md, "Disk full").

use super::{Db, StoreError};
use std::collections::HashMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::{LazyLock, Mutex};

/// Device and inode of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileId {
    /// `st_dev`.
    pub dev: u64,
    /// `st_ino`.
    pub ino: u64,
}

impl FileId {
    /// The identity of the file at `path` now.
    pub fn of(path: &Path) -> std::io::Result<Self> {
        let m = std::fs::metadata(path)?;
        Ok(Self { dev: m.dev(), ino: m.ino() })
    }
}

/// Identity of every database file opened by this process, by path.
static OPENED: LazyLock<Mutex<HashMap<PathBuf, FileId>>> = LazyLock::new(Default::default);

/// Records the identity of the database file at `path` (just opened).
pub fn record(path: &Path) -> Result<(), StoreError> {
    let id = FileId::of(path)?;
    OPENED.lock().unwrap_or_else(|e| e.into_inner()).insert(path.to_path_buf(), id);
    Ok(())
}

/// The path the pool `db` was opened on.
pub fn path_of(db: &Db) -> PathBuf {
    db.connect_options().get_filename().to_path_buf()
}

/// [`StoreError::Gone`] unless the file at the path of `db` is still the one
/// opened (same device and inode). A pool not opened by [`super::open`]
/// (e.g. in memory) passes.
pub fn check(db: &Db) -> Result<(), StoreError> {
    let path = path_of(db);
    let Some(opened) = OPENED.lock().unwrap_or_else(|e| e.into_inner()).get(&path).copied() else {
        return Ok(());
    };
    match FileId::of(&path) {
        Ok(now) if now == opened => Ok(()),
        Ok(_) => Err(StoreError::Gone(format!(
            "the database file {} was replaced by another file after the server opened it; \
             nothing more is stored: restart the server (and check what replaced it)",
            path.display()
        ))),
        Err(e) => Err(StoreError::Gone(format!(
            "the database file {} is gone ({e}) since the server opened it; \
             nothing more is stored: restore it or restart the server",
            path.display()
        ))),
    }
}

/// Start-up check of the existing database file at `path`: a regular file
/// this process may read and write, in a directory it may write (SQLite
/// creates the `-wal` and `-shm` files next to the database).
/// [`StoreError::Unusable`] naming the cause otherwise (a directory, a
/// read-only file system, missing permission).
pub fn check_usable(path: &Path) -> Result<(), StoreError> {
    const HINT: &str = "; the server writes the database file and, next to it, its -wal and -shm files \
                        (a read-only mount, or missing permission?)";
    let meta = std::fs::metadata(path).map_err(|e| StoreError::Unusable(format!("it cannot be read: {e}")))?;
    if meta.is_dir() {
        return Err(StoreError::Unusable("it is a directory, not a database file".into()));
    }
    if !meta.is_file() {
        return Err(StoreError::Unusable("it is not a regular file".into()));
    }
    access(path, libc::R_OK | libc::W_OK)
        .map_err(|e| StoreError::Unusable(format!("it cannot be read and written: {e}{HINT}")))?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    access(dir, libc::W_OK)
        .map_err(|e| StoreError::Unusable(format!("its directory {} cannot be written: {e}{HINT}", dir.display())))
}

/// `access(2)`: whether this process may use `path` in `mode`, the real
/// reason (e.g. `EROFS`, which holds for root too) when not.
fn access(path: &Path, mode: libc::c_int) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    // SAFETY: `c` is a valid NUL-terminated path; access reads it only.
    if unsafe { libc::access(c.as_ptr(), mode) } == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}

/// Bytes available to this process on the file system holding the database
/// file of `db` (`statvfs`'s `f_bavail × f_frsize`).
pub fn free_bytes(db: &Db) -> std::io::Result<u64> {
    let path = path_of(db);
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    statvfs_free(&dir)
}

fn statvfs_free(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let mut stat = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `c` is a valid NUL-terminated path and `stat` is writable memory of the right type.
    let rc = unsafe { libc::statvfs(c.as_ptr(), stat.as_mut_ptr()) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: statvfs returned 0, so it filled `stat`.
    let stat = unsafe { stat.assume_init() };
    // The field types differ between platforms (u32 on some 32-bit ones).
    #[allow(clippy::unnecessary_cast)]
    let (blocks, size) = (stat.f_bavail as u64, stat.f_frsize as u64);
    Ok(blocks.saturating_mul(size))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_deleted_or_replaced_file_fails_the_check() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.db");
        let store = super::super::SqliteStore::open(&path, true).await.unwrap();
        let db = store.pool.clone();
        check(&db).unwrap();
        assert!(free_bytes(&db).unwrap() > 0);
        let moved = dir.path().join("moved.db");
        std::fs::rename(&path, &moved).unwrap();
        let err = check(&db).unwrap_err();
        assert!(matches!(&err, StoreError::Gone(m) if m.contains("is gone")), "{err}");
        std::fs::copy(&moved, &path).unwrap();
        let err = check(&db).unwrap_err();
        assert!(matches!(&err, StoreError::Gone(m) if m.contains("replaced")), "{err}");
        db.close().await;
    }
}
