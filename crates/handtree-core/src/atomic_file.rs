//! Files written atomically: into a temporary sibling, flushed, then renamed over the target,
//! so a reader (or a crash) never sees a half-written file.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// What follows the target's name in a temporary sibling, before the writer's process id.
const TEMP_MARK: &str = ".tmp";

/// The temporary sibling used while `path` is being written: same folder (so the rename is
/// atomic on one file system), hidden (`.name.tmp<pid>`), and unique per process. Every
/// atomic writer of the project (this module's, the safetensors writers) names its temporary
/// file here, so that [`remove_stale_temps`] recognises all of them.
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}{TEMP_MARK}{}", std::process::id()))
}

/// The process id that wrote the temporary sibling named `name`, if `name` is one.
fn temp_writer(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    let (target, pid) = rest.rsplit_once(TEMP_MARK)?;
    if target.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` is alive. Where this cannot be known (no `/proc`), every other
/// process counts as alive and its temporary files are kept.
fn process_alive(pid: u32) -> bool {
    pid == std::process::id()
        || !Path::new("/proc/self").exists()
        || Path::new("/proc").join(pid.to_string()).exists()
}

/// Removes from `dir` the temporary siblings of writers that died before their rename (a
/// `kill -9`, a power cut): what a resumed run or a rewritten folder would otherwise keep
/// forever. Files of live processes and every other file are left alone. Returns the files
/// removed.
pub fn remove_stale_temps(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let Some(pid) = temp_writer(&entry.file_name().to_string_lossy()) else { continue };
        if !process_alive(pid) && entry.file_type()?.is_file() {
            fs::remove_file(entry.path())?;
            removed.push(entry.path());
        }
    }
    removed.sort();
    Ok(removed)
}

/// Writes `path` atomically from whatever `fill` writes. On any error the temporary file is
/// removed and the previous content of `path`, if any, is left untouched.
pub fn write_atomic_with<F>(path: &Path, fill: F) -> io::Result<()>
where
    F: FnOnce(&mut dyn Write) -> io::Result<()>,
{
    let tmp = temp_sibling(path);
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically (temp file + rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_content_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("handtree-atomic-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let target = dir.join("a.txt");
        write_atomic(&target, b"first").unwrap();
        write_atomic(&target, b"second").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"second");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn failed_fill_keeps_old_content() {
        let dir = std::env::temp_dir().join(format!("handtree-atomic-fail-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let target = dir.join("a.txt");
        write_atomic(&target, b"kept").unwrap();
        let err = write_atomic_with(&target, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        });
        assert!(err.is_err());
        assert_eq!(fs::read(&target).unwrap(), b"kept");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stale_temps_of_dead_writers_are_removed_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("handtree-atomic-stale-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        // A process id above Linux's pid_max (2^22) never runs.
        let dead = dir.join(".checkpoint.safetensors.tmp4294967295");
        let mine = temp_sibling(&dir.join("model.safetensors"));
        let keep = ["checkpoint.safetensors", ".hidden.tmp", "notes.tmp12", ".x.tmp12a"];
        for f in keep {
            fs::write(dir.join(f), b"k").unwrap();
        }
        fs::write(&dead, b"half").unwrap();
        fs::write(&mine, b"being written").unwrap();
        assert_eq!(remove_stale_temps(&dir).unwrap(), vec![dead.clone()]);
        assert!(!dead.exists() && mine.exists());
        for f in keep {
            assert!(dir.join(f).exists(), "{f} removed");
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temp_names_are_recognised_exactly() {
        assert_eq!(temp_writer(".a.json.tmp42"), Some(42));
        assert_eq!(temp_writer(".a.tmp1.tmp7"), Some(7));
        for not in ["a.json.tmp42", ".tmp42", ".a.tmp", ".a.tmp4x", "plain"] {
            assert_eq!(temp_writer(not), None, "{not}");
        }
    }
}
