//! Reading input files without trusting them: only regular files (a FIFO would block forever,
//! `/dev/zero` never ends), and never more than the format allows, checked against the
//! file's size before a byte is read.

use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// Opens `path` for reading if it is a regular file of at most `limit` bytes; returns the
/// file and its size.
pub fn open_regular(path: &Path, limit: u64) -> std::io::Result<(std::fs::File, u64)> {
    // metadata() follows symbolic links: a link to /dev/zero is a device, not a file.
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (a folder, a FIFO or a device)",
        ));
    }
    if meta.len() > limit {
        return Err(Error::new(
            ErrorKind::InvalidData,
            format!(
                "{} bytes, more than such a file can hold ({limit} bytes at most)",
                meta.len()
            ),
        ));
    }
    Ok((std::fs::File::open(path)?, meta.len()))
}

/// The whole of a regular file of at most `limit` bytes.
pub fn read_bounded(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    let (file, len) = open_regular(path, limit)?;
    let mut bytes = Vec::with_capacity(len as usize);
    // The file may grow after the check; the limit holds anyway.
    file.take(limit).read_to_end(&mut bytes)?;
    Ok(bytes)
}

/// A regular text file of at most `limit` bytes.
pub fn read_text(path: &Path, limit: u64) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, limit)?)
        .map_err(|_| Error::new(ErrorKind::InvalidData, "not UTF-8 text"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fifo_is_refused_without_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if !made.is_ok_and(|s| s.success()) {
            return;
        }
        let err = read_bounded(&fifo, 100).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::InvalidInput);
    }

    #[test]
    fn a_link_to_dev_zero_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("zero.pgm");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        assert_eq!(
            read_bounded(&link, 1 << 20).unwrap_err().kind(),
            ErrorKind::InvalidInput
        );
    }

    #[test]
    fn a_file_larger_than_its_format_allows_is_refused_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big");
        std::fs::write(&path, vec![0u8; 1000]).unwrap();
        assert_eq!(
            read_bounded(&path, 999).unwrap_err().kind(),
            ErrorKind::InvalidData
        );
        assert_eq!(read_bounded(&path, 1000).unwrap().len(), 1000);
    }
}
