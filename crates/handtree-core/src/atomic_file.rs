//! Files written atomically: into a temporary sibling, flushed, then renamed over the target,
//! so a reader (or a crash) never sees a half-written file.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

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

/// Many files written atomically, made durable together: what a writer of thousands of frames
/// uses (`handtree synth`, the datasets' fixtures), where one `fsync` per file cost a fifth of
/// the run. Each file goes to its temporary sibling unsynced; once [`AtomicBatch::SIZE`] files
/// are waiting (and at [`AtomicBatch::finish`]), one sync of their file system (`syncfs` on
/// Linux, each file's own sync elsewhere) makes them durable, and then each is renamed over its
/// target. So, as with [`write_atomic`], a file appears under its name only whole and on disk.
/// Dropped before `finish` (an error on the way), the batch removes the temporary files it
/// still holds; files already renamed stay. A run killed outright leaves up to a batch of
/// hidden temporary files per folder: the next batch to write into that folder removes them
/// first ([`remove_stale_temps`]).
#[derive(Debug, Default)]
pub struct AtomicBatch {
    /// Written and closed, not yet synced: (temporary sibling, target).
    pending: Mutex<Vec<(PathBuf, PathBuf)>>,
    /// The folders written into so far, each cleared of dead writers' temporary files once.
    folders: Mutex<Vec<PathBuf>>,
}

impl AtomicBatch {
    /// Files waiting before the batch syncs and renames them.
    pub const SIZE: usize = 64;

    /// An empty batch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes `bytes` into `path`'s temporary sibling; the file takes its name at a later sync
    /// (this call's, once enough are waiting, or [`AtomicBatch::finish`]'s). Safe to call from
    /// several threads. An error comes with the file it concerns (this one, or one of the batch
    /// this call synced).
    pub fn write(&self, path: &Path, bytes: &[u8]) -> Result<(), (PathBuf, io::Error)> {
        self.clear_folder_of(path).map_err(|e| (path.to_path_buf(), e))?;
        let tmp = temp_sibling(path);
        if let Err(e) = fs::write(&tmp, bytes) {
            let _ = fs::remove_file(&tmp);
            return Err((path.to_path_buf(), e));
        }
        let due = {
            let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
            pending.push((tmp, path.to_path_buf()));
            (pending.len() >= Self::SIZE).then(|| std::mem::take(&mut *pending))
        };
        match due {
            Some(files) => self.commit(files),
            None => Ok(()),
        }
    }

    /// Removes dead writers' temporary files from `path`'s folder, the first time the batch
    /// writes there.
    fn clear_folder_of(&self, path: &Path) -> io::Result<()> {
        let folder = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let mut folders = self.folders.lock().unwrap_or_else(|e| e.into_inner());
        if !folders.iter().any(|f| f == folder) {
            remove_stale_temps(folder)?;
            folders.push(folder.to_path_buf());
        }
        Ok(())
    }

    /// Syncs and renames every file still waiting; an error comes with the file it concerns.
    pub fn finish(self) -> Result<(), (PathBuf, io::Error)> {
        let files = std::mem::take(&mut *self.pending.lock().unwrap_or_else(|e| e.into_inner()));
        self.commit(files)
    }

    /// Makes `files` durable, then gives each its name; on an error the files not yet renamed
    /// are removed.
    fn commit(&self, files: Vec<(PathBuf, PathBuf)>) -> Result<(), (PathBuf, io::Error)> {
        let mut result = sync_all_of(&files);
        let mut renamed = 0;
        if result.is_ok() {
            for (tmp, path) in &files {
                if let Err(e) = fs::rename(tmp, path) {
                    result = Err((path.clone(), e));
                    break;
                }
                renamed += 1;
            }
        }
        for (tmp, _) in &files[renamed..] {
            let _ = fs::remove_file(tmp);
        }
        result
    }
}

impl Drop for AtomicBatch {
    fn drop(&mut self) {
        let pending = self.pending.get_mut().unwrap_or_else(|e| e.into_inner());
        for (tmp, _) in pending.drain(..) {
            let _ = fs::remove_file(tmp);
        }
    }
}

/// Makes the written, closed `files` durable: one `syncfs` of each file system they lie on (on
/// Linux; a batch's files nearly always share one), else each file's own `fsync`. An error
/// names the target whose file failed.
fn sync_all_of(files: &[(PathBuf, PathBuf)]) -> Result<(), (PathBuf, io::Error)> {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::MetadataExt;
        use std::os::unix::io::AsRawFd;
        let mut devices = Vec::new();
        for (tmp, path) in files {
            let named = |e| (path.clone(), e);
            let device = fs::metadata(tmp).map_err(named)?.dev();
            if !devices.contains(&device) {
                devices.push(device);
                let file = File::open(tmp).map_err(named)?;
                // SAFETY: a valid open descriptor; syncfs reads nothing else.
                if unsafe { libc::syncfs(file.as_raw_fd()) } != 0 {
                    return Err(named(io::Error::last_os_error()));
                }
            }
        }
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    {
        for (tmp, path) in files {
            File::open(tmp).and_then(|f| f.sync_all()).map_err(|e| (path.clone(), e))?;
        }
        Ok(())
    }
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

    #[test]
    fn a_batch_names_its_files_only_when_synced_and_cleans_up_when_dropped() {
        let dir = std::env::temp_dir().join(format!("handtree-atomic-batch-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let name = |i: usize| dir.join(format!("f{i}.bin"));
        let batch = AtomicBatch::new();
        for i in 0..AtomicBatch::SIZE - 1 {
            batch.write(&name(i), &[i as u8; 3]).unwrap();
        }
        // Nothing has its name yet: only temporary siblings.
        assert!((0..AtomicBatch::SIZE - 1).all(|i| !name(i).exists()));
        batch.write(&name(AtomicBatch::SIZE - 1), b"last").unwrap();
        assert!((0..AtomicBatch::SIZE - 1).all(|i| fs::read(name(i)).unwrap() == [i as u8; 3]));
        assert_eq!(fs::read(name(AtomicBatch::SIZE - 1)).unwrap(), b"last");
        // A second round: finish names what waits.
        batch.write(&name(100), b"a").unwrap();
        batch.finish().unwrap();
        assert_eq!(fs::read(name(100)).unwrap(), b"a");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), AtomicBatch::SIZE + 1, "no temporary file left");
        // Dropped unfinished (an error elsewhere): its waiting files are removed, the named kept.
        let batch = AtomicBatch::new();
        batch.write(&name(200), b"never").unwrap();
        batch.write(&name(0), b"not over the old one").unwrap();
        drop(batch);
        assert!(!name(200).exists());
        assert_eq!(fs::read(name(0)).unwrap(), [0u8; 3]);
        assert_eq!(fs::read_dir(&dir).unwrap().count(), AtomicBatch::SIZE + 1);
        // A killed writer's temporary files are removed by the next batch writing there.
        let dead = dir.join(".f1.bin.tmp4294967295");
        fs::write(&dead, b"half").unwrap();
        let batch = AtomicBatch::new();
        batch.write(&name(1), b"again").unwrap();
        batch.finish().unwrap();
        assert!(!dead.exists());
        assert_eq!(fs::read_dir(&dir).unwrap().count(), AtomicBatch::SIZE + 1);
        // A file that cannot be written is an error naming nothing half-written.
        let batch = AtomicBatch::new();
        assert!(batch.write(&dir.join("no-such-folder").join("x"), b"x").is_err());
        batch.finish().unwrap();
        fs::remove_dir_all(&dir).unwrap();
    }
}
