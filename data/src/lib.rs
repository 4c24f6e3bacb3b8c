//! The one way to find and read the data the project ships in `data/`.
//!
//! Every test, bench, example and build script that uses the authors' logs, their trained
//! actor or the reference vectors asks this crate for the file by its path relative to
//! `data/` (for example `reference-vectors/hexapod_cpg.csv`), so nothing reaches outside the
//! repository. The folder is this crate's own directory (`CARGO_MANIFEST_DIR`); the
//! environment variable [`ENV`] (`GANGLION_DATA`) points elsewhere, e.g. at a copy next to an
//! installed binary.
//!
//! Large CSV files are stored gzip-compressed (`name.csv.gz`). A request for `name.csv` finds
//! either form, and [`read_text`] decompresses any file that starts with the gzip magic bytes,
//! so callers never care which form is on disk.

use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The environment variable that overrides the data folder.
pub const ENV: &str = "GANGLION_DATA";

/// The gzip magic bytes (RFC 1952 §2.3.1).
const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// Why a data file could not be found or read. Each variant names the file.
#[derive(Debug)]
pub enum Error {
    /// The file is in neither form (`name` nor `name.gz`) under the data folder.
    Missing {
        /// The requested path, relative to the data folder.
        name: String,
        /// Where it was expected (without the optional `.gz`).
        expected: PathBuf,
    },
    /// The file exists but reading it failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid gzip, or its content is not UTF-8 text.
    Decode {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Missing { name, expected } => write!(
                f,
                "data file `{name}` not found: expected {} (or the same with .gz) in the data \
                 folder {}; it ships with the repository in data/ (set {ENV} to use another \
                 folder)",
                expected.display(),
                expected
                    .parent()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default()
            ),
            // The cause is the source (shown after this by a chain printer), not repeated here.
            Error::Io { path, .. } => write!(f, "reading {}", path.display()),
            Error::Decode { path, reason } => write!(f, "decoding {}: {reason}", path.display()),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// The data folder: `$GANGLION_DATA` if set and non-empty, else the repository's `data/`.
pub fn root() -> PathBuf {
    match std::env::var_os(ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")),
    }
}

/// The path of the data file `name` (relative to the data folder), in whichever form exists:
/// `name` itself, or `name.gz`.
pub fn path(name: &str) -> Result<PathBuf, Error> {
    let expected = root().join(name);
    if expected.is_file() {
        return Ok(expected);
    }
    let gz = with_gz(&expected);
    if gz.is_file() {
        return Ok(gz);
    }
    Err(Error::Missing {
        name: name.to_string(),
        expected,
    })
}

/// The text of the data file `name` (see [`path`]), decompressed if it is gzip.
pub fn read_to_string(name: &str) -> Result<String, Error> {
    read_text(&path(name)?)
}

/// The bytes of the data file `name` (see [`path`]), decompressed if it is gzip.
pub fn read(name: &str) -> Result<Vec<u8>, Error> {
    read_bytes(&path(name)?)
}

/// The files of the data folder `dir` whose names (without a trailing `.gz`) start with
/// `prefix` and end with `suffix`, sorted by name. Fails if the folder is missing.
pub fn files(dir: &str, prefix: &str, suffix: &str) -> Result<Vec<PathBuf>, Error> {
    let folder = root().join(dir);
    list(&folder, prefix, suffix).map_err(|e| match e {
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            Error::Missing {
                name: dir.to_string(),
                expected: folder,
            }
        }
        e => e,
    })
}

/// The files of any folder whose names (without a trailing `.gz`) start with `prefix` and
/// end with `suffix`, sorted by name.
pub fn list(folder: &Path, prefix: &str, suffix: &str) -> Result<Vec<PathBuf>, Error> {
    let io = |source| Error::Io {
        path: folder.to_path_buf(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(folder).map_err(io)? {
        let p = entry.map_err(io)?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let plain = name.strip_suffix(".gz").unwrap_or(name);
        if plain.starts_with(prefix) && plain.ends_with(suffix) && p.is_file() {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// The bytes of any file, decompressed if they start with the gzip magic bytes.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, Error> {
    let raw = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if !raw.starts_with(&GZIP_MAGIC) {
        return Ok(raw);
    }
    let mut out = Vec::with_capacity(raw.len() * 4);
    flate2::read::GzDecoder::new(raw.as_slice())
        .read_to_end(&mut out)
        .map_err(|e| Error::Decode {
            path: path.to_path_buf(),
            reason: format!("gzip: {e}"),
        })?;
    Ok(out)
}

/// The text of any file (plain or gzip), as UTF-8.
pub fn read_text(path: &Path) -> Result<String, Error> {
    String::from_utf8(read_bytes(path)?).map_err(|e| Error::Decode {
        path: path.to_path_buf(),
        reason: format!("not UTF-8 text: {e}"),
    })
}

fn with_gz(p: &Path) -> PathBuf {
    let mut s = p.as_os_str().to_owned();
    s.push(".gz");
    PathBuf::from(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn finds_compressed_files_by_their_plain_name_and_decodes_them() {
        let text = read_to_string("reference-vectors/hexapod_ik.csv").unwrap();
        assert!(
            text.starts_with("leg,r,"),
            "{}",
            text.lines().next().unwrap_or("")
        );
        assert!(path("reference-vectors/hexapod_ik.csv")
            .unwrap()
            .to_string_lossy()
            .ends_with(".csv.gz"));
        // A plain file is read as it is.
        let json = read_to_string("deep-sea-snake/converted/model-50000.weights.json").unwrap();
        assert!(json.trim_start().starts_with('{'));
    }

    #[test]
    fn a_missing_file_names_itself_and_where_it_was_expected() {
        let e = read_to_string("reference-vectors/no_such.csv").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("`reference-vectors/no_such.csv`"), "{msg}");
        assert!(
            msg.contains(&root().join("reference-vectors").display().to_string()),
            "{msg}"
        );
        assert!(msg.contains(ENV), "{msg}");
        let e = files("no-such-folder", "", ".csv").unwrap_err();
        assert!(matches!(e, Error::Missing { .. }), "{e}");
    }

    #[test]
    fn lists_logs_in_either_form_sorted() {
        let logs = files("deep-sea-snake/converted", "ExperienceReplay_", ".csv").unwrap();
        assert_eq!(logs.len(), 5, "{logs:?}");
        let mut sorted = logs.clone();
        sorted.sort();
        assert_eq!(logs, sorted);
    }

    #[test]
    fn gzip_and_plain_give_the_same_text_and_bad_gzip_is_an_error() {
        let dir = std::env::temp_dir().join(format!("ganglion-data-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let plain = dir.join("a.csv");
        std::fs::write(&plain, "x,y\n1,2\n").unwrap();
        let gz = dir.join("b.csv.gz");
        let mut enc =
            flate2::write::GzEncoder::new(std::fs::File::create(&gz).unwrap(), Default::default());
        enc.write_all(b"x,y\n1,2\n").unwrap();
        enc.finish().unwrap();
        assert_eq!(read_text(&plain).unwrap(), read_text(&gz).unwrap());
        let bad = dir.join("c.csv.gz");
        std::fs::write(&bad, [0x1f, 0x8b, 0, 1, 2, 3]).unwrap();
        let e = read_text(&bad).unwrap_err();
        assert!(matches!(e, Error::Decode { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
