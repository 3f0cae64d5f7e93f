//! Outputs that never destroy data. Every command that writes a file or a folder plans it
//! here first: the output must not be one of the command's inputs (compared as files, by
//! device and inode, so `./x`, an absolute path, a symbolic link or a hard link to an input
//! are all caught), an existing output is only replaced when the user said `--force`, and
//! the work goes to a new temporary sibling (`NAME.partial`, never an existing file) that
//! takes the real name only when it is complete.

use std::fs;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum OutputError {
    #[error("{}: is {input_role} {}; an output never replaces an input (choose another name)", output.display(), input.display())]
    IsInput {
        output: PathBuf,
        input: PathBuf,
        input_role: &'static str,
    },
    #[error("{}: the folder would be replaced, and it holds the input {}; choose another folder", output.display(), input.display())]
    HoldsInput { output: PathBuf, input: PathBuf },
    #[error("{}: already exists; pass --force to replace it", path.display())]
    Exists { path: PathBuf },
    #[error("{}: already exists and {why}; kinectd only replaces its own outputs, choose another name", path.display())]
    NotReplaceable { path: PathBuf, why: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: the folder {} does not exist", path.display(), folder.display())]
    NoFolder { path: PathBuf, folder: PathBuf },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Whether an output is one file or a folder of files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    File,
    Folder,
}

/// The same file or folder on disk (device and inode), whatever the spelling.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (fs::metadata(a), fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Whether `path` is `folder` or lies somewhere inside it (by identity, not spelling).
fn is_within(path: &Path, folder: &Path) -> bool {
    let Ok(folder_meta) = fs::metadata(folder) else {
        return false;
    };
    let Ok(mut at) = fs::canonicalize(path) else {
        return false;
    };
    loop {
        if let Ok(m) = fs::metadata(&at) {
            if m.dev() == folder_meta.dev() && m.ino() == folder_meta.ino() {
                return true;
            }
        }
        if !at.pop() {
            return false;
        }
    }
}

/// An output being written: write to [`PendingOutput::path`], then [`PendingOutput::commit`].
/// Dropped without a commit (an error, an interruption), the temporary output is removed and
/// whatever the real name held before is untouched.
#[derive(Debug)]
pub struct PendingOutput {
    target: PathBuf,
    temp: PathBuf,
    /// The temporary file as created (O_EXCL, O_NOFOLLOW), so it is written through the
    /// descriptor that made it and never reopened by name.
    file: Option<fs::File>,
    kind: OutputKind,
    done: bool,
}

/// The bytes an unprivileged user may still write in the file system holding `path`, or
/// `None` when the system does not say.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c_path = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: an all-zero statvfs is a valid value of this plain C struct.
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: statvfs reads the NUL-terminated path and writes one struct, both of which
    // live here for the call.
    let ok = unsafe { libc::statvfs(c_path.as_ptr(), &mut stat) } == 0;
    // The fields are 64-bit here and narrower on some other targets.
    #[allow(clippy::useless_conversion)]
    let free = u64::from(stat.f_bavail).saturating_mul(u64::from(stat.f_frsize));
    ok.then_some(free)
}

/// The folder `path` is in (`.` for a bare name).
pub fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Checks that a folder about to be replaced is one of this command's own outputs.
pub type ReplaceableCheck = fn(&Path) -> Result<(), String>;

impl PendingOutput {
    /// Plans `target`: refuses one of `inputs` (the files and folders the command reads), an
    /// existing output without `force`, and an existing folder that `replaceable` rejects;
    /// then creates the temporary sibling.
    pub fn plan(
        target: &Path,
        kind: OutputKind,
        inputs: &[PathBuf],
        force: bool,
        replaceable: Option<ReplaceableCheck>,
    ) -> Result<PendingOutput, OutputError> {
        for input in inputs {
            if same_file(target, input) {
                return Err(OutputError::IsInput {
                    output: target.to_path_buf(),
                    input: input.clone(),
                    input_role: "the same file as the input",
                });
            }
            if is_within(target, input) && target.exists() {
                return Err(OutputError::IsInput {
                    output: target.to_path_buf(),
                    input: input.clone(),
                    input_role: "part of the input",
                });
            }
            if kind == OutputKind::Folder && is_within(input, target) {
                return Err(OutputError::HoldsInput {
                    output: target.to_path_buf(),
                    input: input.clone(),
                });
            }
        }
        match fs::symlink_metadata(target) {
            Ok(meta) => {
                let empty_folder = meta.is_dir()
                    && fs::read_dir(target)
                        .map(|mut d| d.next().is_none())
                        .unwrap_or(false);
                match kind {
                    OutputKind::File if meta.is_dir() => {
                        return Err(OutputError::NotReplaceable {
                            path: target.to_path_buf(),
                            why: "is a folder".into(),
                        })
                    }
                    OutputKind::Folder if !meta.is_dir() => {
                        return Err(OutputError::NotReplaceable {
                            path: target.to_path_buf(),
                            why: "is not a folder".into(),
                        })
                    }
                    _ => {}
                }
                if !empty_folder {
                    if !force {
                        return Err(OutputError::Exists {
                            path: target.to_path_buf(),
                        });
                    }
                    if let Some(check) = replaceable {
                        check(target).map_err(|why| OutputError::NotReplaceable {
                            path: target.to_path_buf(),
                            why,
                        })?;
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(OutputError::Io {
                    path: target.to_path_buf(),
                    source,
                })
            }
        }
        let parent = folder_of(target);
        // Files and folders alike go into a folder that exists: a mistyped path is an error,
        // not a new tree of folders.
        if !parent.is_dir() {
            return Err(OutputError::NoFolder {
                path: target.to_path_buf(),
                folder: parent,
            });
        }
        let (temp, file) = create_temp(target, kind)?;
        Ok(PendingOutput {
            target: target.to_path_buf(),
            temp,
            file,
            kind,
            done: false,
        })
    }

    /// The temporary file, opened for writing by its creation (once; `None` for a folder or
    /// when taken already).
    pub fn take_file(&mut self) -> Option<fs::File> {
        self.file.take()
    }

    /// Where the output is written until it is committed.
    pub fn path(&self) -> &Path {
        &self.temp
    }

    /// The name the output takes when committed.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Gives the finished output its real name, replacing what the name held (already
    /// checked to be replaceable).
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        self.done = true;
        match self.kind {
            // rename(2) replaces a file atomically: at every moment the name holds either the
            // old file or the complete new one.
            OutputKind::File => fs::rename(&self.temp, &self.target).map_err(io(&self.target))?,
            OutputKind::Folder => {
                let old = match fs::symlink_metadata(&self.target) {
                    Ok(_) => {
                        let aside = unused_sibling(&self.target, "replaced")?;
                        fs::rename(&self.target, &aside).map_err(io(&self.target))?;
                        Some(aside)
                    }
                    Err(_) => None,
                };
                if let Err(source) = fs::rename(&self.temp, &self.target) {
                    if let Some(aside) = &old {
                        let _ = fs::rename(aside, &self.target);
                    }
                    return Err(OutputError::Io {
                        path: self.target.clone(),
                        source,
                    });
                }
                if let Some(aside) = old {
                    fs::remove_dir_all(&aside).map_err(io(&aside))?;
                }
            }
        }
        Ok(self.target.clone())
    }
}

impl Drop for PendingOutput {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        let _ = match self.kind {
            OutputKind::File => fs::remove_file(&self.temp),
            OutputKind::Folder => fs::remove_dir_all(&self.temp),
        };
    }
}

/// For a [`ReplaceableCheck`]: whether every entry of `dir` is one `ours` accepts (by name
/// and type), naming the first that is not.
pub fn holds_only(dir: &Path, ours: impl Fn(&str, fs::FileType) -> bool) -> Result<(), String> {
    let entries = fs::read_dir(dir).map_err(|e| format!("cannot be listed ({e})"))?;
    for entry in entries {
        let entry = entry.map_err(|e| format!("cannot be listed ({e})"))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let kind = entry
            .file_type()
            .map_err(|e| format!("cannot be listed ({e})"))?;
        if !ours(&name, kind) {
            return Err(format!("holds `{name}`, which kinectd did not write"));
        }
    }
    Ok(())
}

/// `NAME.TAG`, or `NAME.TAG.2`, … : a sibling name nothing uses yet.
fn unused_sibling(target: &Path, tag: &str) -> Result<PathBuf, OutputError> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    for n in 1..1000 {
        let candidate = if n == 1 {
            target.with_file_name(format!("{name}.{tag}"))
        } else {
            target.with_file_name(format!("{name}.{tag}.{n}"))
        };
        if fs::symlink_metadata(&candidate).is_err() {
            return Ok(candidate);
        }
    }
    Err(OutputError::Io {
        path: target.to_path_buf(),
        source: std::io::Error::other(format!("no free `{name}.{tag}.N` name beside it")),
    })
}

/// Creates the temporary sibling exclusively (and, a file, without following a link), so it
/// can never be an existing file; a file comes with its descriptor.
fn create_temp(
    target: &Path,
    kind: OutputKind,
) -> Result<(PathBuf, Option<fs::File>), OutputError> {
    use std::os::unix::fs::OpenOptionsExt;
    for _ in 0..1000 {
        let candidate = unused_sibling(target, "partial")?;
        let created = match kind {
            OutputKind::File => fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .custom_flags(libc::O_NOFOLLOW)
                .open(&candidate)
                .map(Some),
            OutputKind::Folder => fs::create_dir(&candidate).map(|()| None),
        };
        match created {
            Ok(file) => return Ok((candidate, file)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(source) => {
                return Err(OutputError::Io {
                    path: target.to_path_buf(),
                    source: std::io::Error::new(
                        source.kind(),
                        format!("cannot create {}: {source}", candidate.display()),
                    ),
                })
            }
        }
    }
    Err(OutputError::Io {
        path: target.to_path_buf(),
        source: std::io::Error::other("no free temporary name beside it"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_file(
        target: &Path,
        inputs: &[&Path],
        force: bool,
    ) -> Result<PendingOutput, OutputError> {
        let inputs: Vec<PathBuf> = inputs.iter().map(|p| p.to_path_buf()).collect();
        PendingOutput::plan(target, OutputKind::File, &inputs, force, None)
    }

    #[test]
    fn an_input_is_refused_under_any_spelling_even_with_force() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("x.mcap");
        fs::write(&input, b"data").unwrap();
        let link = dir.path().join("hard.mcap");
        fs::hard_link(&input, &link).unwrap();
        let sym = dir.path().join("sym.mcap");
        std::os::unix::fs::symlink(&input, &sym).unwrap();
        let dotted = dir.path().join(".").join("x.mcap");
        for spelling in [&input, &link, &sym, &dotted] {
            let err = plan_file(spelling, &[&input], true).unwrap_err();
            assert!(
                matches!(err, OutputError::IsInput { .. }),
                "{spelling:?}: {err}"
            );
        }
        assert_eq!(fs::read(&input).unwrap(), b"data");
    }

    #[test]
    fn an_existing_output_needs_force_and_is_replaced_only_on_commit() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.mcap");
        fs::write(&out, b"old").unwrap();
        assert!(matches!(
            plan_file(&out, &[], false).unwrap_err(),
            OutputError::Exists { .. }
        ));
        let pending = plan_file(&out, &[], true).unwrap();
        fs::write(pending.path(), b"new").unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"old", "untouched until committed");
        pending.commit().unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"new");
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary left"
        );
    }

    #[test]
    fn an_output_is_written_through_the_descriptor_that_created_it_not_by_name() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim.txt");
        fs::write(&victim, "kept").unwrap();
        let mut pending = plan_file(&dir.path().join("out.mcap"), &[], false).unwrap();
        let mut file = pending
            .take_file()
            .expect("a file output has its descriptor");
        // Someone swaps the temporary name for a link to another file: writing goes on
        // into the file kinectd created, and the link's target is untouched.
        fs::remove_file(pending.path()).unwrap();
        std::os::unix::fs::symlink(&victim, pending.path()).unwrap();
        file.write_all(b"recording").unwrap();
        assert_eq!(fs::read_to_string(&victim).unwrap(), "kept");
        assert!(pending.take_file().is_none(), "taken once");
    }

    #[test]
    fn an_uncommitted_output_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.mcap");
        let pending = plan_file(&out, &[], false).unwrap();
        fs::write(pending.path(), b"half").unwrap();
        drop(pending);
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn the_temporary_name_never_reuses_an_existing_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.mcap");
        let earlier = dir.path().join("out.mcap.partial");
        fs::write(&earlier, b"an earlier run's unfinished recording").unwrap();
        let pending = plan_file(&out, &[&earlier], false).unwrap();
        assert_ne!(pending.path(), earlier.as_path());
        drop(pending);
        assert_eq!(
            fs::read(&earlier).unwrap(),
            b"an earlier run's unfinished recording"
        );
    }

    #[test]
    fn an_output_in_a_missing_folder_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("typo").join("out.mcap");
        let err = plan_file(&out, &[], false).unwrap_err();
        assert!(matches!(err, OutputError::NoFolder { .. }), "{err}");
        assert!(err.to_string().contains("typo"), "{err}");
        assert!(!dir.path().join("typo").exists());
    }

    #[test]
    fn a_folder_holding_the_input_is_never_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("export");
        fs::create_dir(&folder).unwrap();
        let input = folder.join("x.mcap");
        fs::write(&input, b"data").unwrap();
        let err = PendingOutput::plan(
            &folder,
            OutputKind::Folder,
            std::slice::from_ref(&input),
            true,
            None,
        )
        .unwrap_err();
        assert!(matches!(err, OutputError::HoldsInput { .. }), "{err}");
    }

    #[test]
    fn a_folder_replaces_an_old_one_whole_when_its_check_allows() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("export");
        fs::create_dir(&folder).unwrap();
        fs::write(folder.join("INDEX.txt"), b"old").unwrap();
        fs::write(folder.join("d-1.0-2.pgm"), b"old").unwrap();
        let refuse: ReplaceableCheck = |_| Err("holds files kinectd did not write".into());
        assert!(matches!(
            PendingOutput::plan(&folder, OutputKind::Folder, &[], true, Some(refuse)).unwrap_err(),
            OutputError::NotReplaceable { .. }
        ));
        let allow: ReplaceableCheck = |_| Ok(());
        let pending =
            PendingOutput::plan(&folder, OutputKind::Folder, &[], true, Some(allow)).unwrap();
        fs::write(pending.path().join("INDEX.txt"), b"new").unwrap();
        pending.commit().unwrap();
        assert_eq!(fs::read(folder.join("INDEX.txt")).unwrap(), b"new");
        assert!(!folder.join("d-1.0-2.pgm").exists());
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
