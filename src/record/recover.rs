//! Recovery of recordings that were cut off or damaged: every message of every intact chunk
//! is copied, with its schemas, channels and metadata, into a new, finished and indexed file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::output::{OutputKind, PendingOutput};
use crate::record::reader::{Item, ReadError, RecordingReader};
use crate::record::writer::RecordError;

/// What recovery saved.
#[derive(Debug)]
pub struct RecoveryReport {
    pub output: PathBuf,
    pub input_bytes: u64,
    /// Bytes of the input read before the end or the damage.
    pub bytes_used: u64,
    /// Bytes of the input up to the end of the last whole record read (before the cut
    /// record when the file ends in the middle of one).
    pub whole_record_bytes: u64,
    pub messages: BTreeMap<String, u64>,
    /// Why reading stopped early, if it did (`None`: the input was a finished file).
    pub stopped_by: Option<ReadError>,
    /// Damaged stretches skipped on the way (reading went on after each).
    pub skipped: Vec<String>,
}

impl RecoveryReport {
    pub fn total_messages(&self) -> u64 {
        self.messages.values().sum()
    }

    /// What was recovered, from where, as `kinectd recover` says it: a cut-off file's bytes
    /// in whole records apart from the cut record's.
    pub fn summary_line(&self, input: &Path) -> String {
        let cut = match self
            .stopped_by
            .as_ref()
            .is_some_and(ReadError::is_truncation)
        {
            true => self.bytes_used.saturating_sub(self.whole_record_bytes),
            false => 0,
        };
        let read = match (cut, self.bytes_used == self.input_bytes) {
            (0, true) => format!("all {} bytes read", self.input_bytes),
            (0, false) => format!("{} of {} bytes read", self.bytes_used, self.input_bytes),
            (cut, _) => format!(
                "{} of {} bytes in whole records; the last {cut} are a record cut off, left out",
                self.whole_record_bytes, self.input_bytes
            ),
        };
        format!(
            "recovered {} messages from {} ({read}) into {}",
            self.total_messages(),
            input.display(),
            self.output.display()
        )
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error(transparent)]
    Read(ReadError),
    #[error(transparent)]
    Write(#[from] RecordError),
    #[error("{}: holds no readable message: {reason}", path.display())]
    Nothing { path: PathBuf, reason: String },
}

/// Copies everything readable from `input` into a finished recording at `output`, which
/// must not be the input and replaces an existing file only with `force`. `progress` hears
/// how many bytes of the input have been read after every record copied.
pub fn recover(
    input: &Path,
    output: &Path,
    force: bool,
    progress: &mut dyn FnMut(u64),
) -> Result<RecoveryReport, RecoverError> {
    let input_bytes = std::fs::metadata(input)
        .map(|m| m.len())
        .map_err(|source| {
            RecoverError::Read(ReadError::Io {
                path: input.to_path_buf(),
                source,
            })
        })?;
    let mut reader = RecordingReader::open(input).map_err(RecoverError::Read)?;
    let mut pending = PendingOutput::plan(
        output,
        OutputKind::File,
        &[input.to_path_buf()],
        force,
        None,
    )
    .map_err(RecordError::from)?;
    let file = pending.take_file().ok_or_else(|| RecordError::Create {
        path: pending.path().to_path_buf(),
        source: std::io::Error::other("its temporary file was already taken"),
    })?;
    let mcap_err = |what: &'static str| {
        let path = output.to_path_buf();
        move |source| RecordError::Mcap { path, what, source }
    };
    let mut writer = mcap::WriteOptions::new()
        .profile(crate::channels::schema::PROFILE)
        .library(format!("kinectd {} (recovered)", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(file)
        .map_err(mcap_err("starting the file"))?;
    let mut schema_ids = BTreeMap::new();
    let mut channel_ids = BTreeMap::new();
    let mut messages = BTreeMap::new();
    let stopped_by = loop {
        let item = match reader.next_item() {
            Ok(Some(item)) => item,
            Ok(None) => break None,
            Err(e) => break Some(e),
        };
        match item {
            Item::Schema(s) => {
                let id = writer
                    .add_schema(&s.name, &s.encoding, &s.data)
                    .map_err(mcap_err("copying a schema"))?;
                schema_ids.insert(s.id, id);
            }
            Item::Channel(c) => {
                // Schema 0 means "no schema" in MCAP.
                let schema = schema_ids.get(&c.schema_id).copied().unwrap_or(0);
                let id = writer
                    .add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(mcap_err("copying a channel"))?;
                channel_ids.insert(c.id, id);
            }
            Item::Message(m) => {
                let channel_id = channel_ids[&m.channel.id];
                writer
                    .write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id,
                            sequence: m.sequence,
                            log_time: m.log_time,
                            publish_time: m.publish_time,
                        },
                        &m.data,
                    )
                    .map_err(mcap_err("copying a message"))?;
                *messages.entry(m.channel.topic.clone()).or_insert(0) += 1;
            }
            Item::Metadata(m) => writer
                .write_metadata(&m)
                .map_err(mcap_err("copying metadata"))?,
            Item::Attachment {
                name,
                media_type,
                data,
            } => writer
                .attach(&mcap::Attachment {
                    log_time: 0,
                    create_time: 0,
                    name,
                    media_type,
                    data: data.into(),
                })
                .map_err(mcap_err("copying an attachment"))?,
        }
        progress(reader.offset());
    };
    // The end (or the damage) is found by reading past the last record.
    progress(reader.offset());
    if messages.is_empty() {
        return Err(RecoverError::Nothing {
            path: input.to_path_buf(),
            reason: stopped_by
                .map(|e| e.to_string())
                .unwrap_or_else(|| "the file is finished but empty".into()),
        });
    }
    writer.finish().map_err(mcap_err("finishing"))?;
    drop(writer);
    pending.commit().map_err(RecordError::from)?;
    Ok(RecoveryReport {
        output: output.to_path_buf(),
        input_bytes,
        bytes_used: reader.offset(),
        whole_record_bytes: reader.whole_records_end(),
        messages,
        stopped_by,
        skipped: reader
            .take_skipped()
            .iter()
            .map(|e| e.to_string())
            .collect(),
    })
}
