//! Names and paths taken from data (a manifest, a results file, a folder listing), which
//! is untrusted input: a name must be one plain file-name component, and a path built
//! from names must stay inside its root, symlinks included.

use std::path::{Component, Path, PathBuf};

use crate::error::{Error, Result};

/// The longest name accepted, in bytes.
pub const MAX_NAME_BYTES: usize = 128;

/// Checks that `name` (what the data calls `what`, e.g. `shape id`) is a plain
/// file-name component: not empty, at most [`MAX_NAME_BYTES`], no path separator, no
/// control character, not starting with a dot or a dash (so not `.` or `..`, nothing
/// hidden, nothing a command line reads as an option).
pub fn check_name(what: &str, name: &str) -> Result<()> {
    let why = if name.is_empty() {
        Some("is empty".to_owned())
    } else if name.len() > MAX_NAME_BYTES {
        Some(format!(
            "is {} bytes long (at most {MAX_NAME_BYTES})",
            name.len()
        ))
    } else if name.contains(['/', '\\']) {
        Some("contains a path separator".to_owned())
    } else if name.chars().any(char::is_control) {
        Some("contains a control character".to_owned())
    } else if name.starts_with('.') {
        Some("starts with a dot".to_owned())
    } else if name.starts_with('-') {
        Some("starts with a dash".to_owned())
    } else {
        None
    };
    match why {
        Some(why) => Err(Error::invalid(
            format!("{what} {name:?}"),
            format!("{why}; a name must be a plain file name"),
        )),
        None => Ok(()),
    }
}

/// Checks that `relative` (what the data calls `what`) is a relative path of plain
/// components (no root, no `..`, no `.`), each a valid [`check_name`] name.
pub fn check_relative(what: &str, relative: &str) -> Result<()> {
    let path = Path::new(relative);
    if relative.is_empty() || path.is_absolute() {
        return Err(Error::invalid(
            format!("{what} {relative:?}"),
            "must be a relative path inside the folder",
        ));
    }
    for c in path.components() {
        match c {
            Component::Normal(part) => check_name(what, &part.to_string_lossy())?,
            _ => {
                return Err(Error::invalid(
                    format!("{what} {relative:?}"),
                    "must be a relative path of plain names (no '..', '.' or root)",
                ));
            }
        }
    }
    Ok(())
}

/// `root` joined with `names` (each checked by [`check_name`]); when the result
/// exists, it is resolved (symlinks followed) and must still lie inside the resolved
/// `root`, else the error names the path and where it leads.
pub fn join_under(root: &Path, what: &str, names: &[&str]) -> Result<PathBuf> {
    let mut path = root.to_path_buf();
    for name in names {
        check_name(what, name)?;
        path.push(name);
    }
    confine(root, &path)?;
    Ok(path)
}

/// Checks that `path` (a path under `root`, as `root.join(...)` builds it) resolves to a
/// place inside `root` (also resolved), symlinks followed: `path` itself when it exists,
/// else its nearest existing ancestor below `root`, so that a file about to be created
/// inside a linked folder is caught too. A symlink inside a dataset must not lead out of
/// it.
pub fn confine(root: &Path, path: &Path) -> Result<()> {
    let mut probe = path;
    let resolved = loop {
        if let Ok(resolved) = probe.canonicalize() {
            break resolved;
        }
        match probe.parent() {
            Some(parent) if parent != root && parent.starts_with(root) => probe = parent,
            _ => return Ok(()),
        }
    };
    let base = root
        .canonicalize()
        .map_err(|e| Error::from(e).in_file(root))?;
    if resolved.starts_with(&base) {
        Ok(())
    } else {
        Err(Error::invalid(
            probe.display().to_string(),
            format!(
                "leads outside {} (to {}): a symlink out of the dataset is refused",
                base.display(),
                resolved.display()
            ),
        ))
    }
}

/// [`confine`] for an output path the user chose: checked when it lies under `root` as
/// written (a report written into the dataset's `eval/`), left alone elsewhere (where
/// the user's outputs go is the user's choice).
pub fn confine_if_inside(root: &Path, path: &Path) -> Result<()> {
    if path.starts_with(root) {
        confine(root, path)
    } else {
        Ok(())
    }
}

/// [`confine`] for a folder and every symlink inside it, down to `depth` levels (a
/// shape folder's files and its `views/NN/` files at depth 3): a link to a file outside
/// the dataset, such as `points.ply -> /etc/passwd`, is refused before anything reads it.
pub fn confine_tree(root: &Path, dir: &Path, depth: usize) -> Result<()> {
    confine(root, dir)?;
    if depth == 0 {
        return Ok(());
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries {
        let entry = entry.map_err(|e| Error::from(e).in_file(dir))?;
        let kind = entry
            .file_type()
            .map_err(|e| Error::from(e).in_file(entry.path()))?;
        if kind.is_symlink() {
            confine(root, &entry.path())?;
        } else if kind.is_dir() {
            confine_tree(root, &entry.path(), depth - 1)?;
        }
    }
    Ok(())
}
