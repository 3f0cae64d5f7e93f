//! A streaming MCAP reader that trusts nothing: it reads any file front to back with bounded
//! memory, yields messages only from chunks whose CRC checks out, and tells a file that was
//! cut off (everything before the cut is usable) from one that is damaged.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use thiserror::Error;

/// No record kinectd writes is anywhere near this; larger lengths are damage or hostility.
const RECORD_LENGTH_LIMIT: usize = 256 << 20;

#[derive(Debug, Error)]
pub enum ReadError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not an MCAP file (it does not start with the MCAP magic bytes)", path.display())]
    NotMcap { path: PathBuf },
    #[error("{}: ends after {offset} bytes in the middle of a record: the recording was cut off ({messages} messages before the cut are readable; `kinectd recover` makes a finished file of them)", path.display())]
    Truncated {
        path: PathBuf,
        offset: u64,
        messages: u64,
    },
    #[error("{}: damaged at byte {offset}: {source} ({messages} messages before it are readable)", path.display())]
    Damaged {
        path: PathBuf,
        offset: u64,
        messages: u64,
        source: mcap::McapError,
    },
    #[error("{}: channel {channel} is used before it is declared (byte {offset})", path.display())]
    UnknownChannel {
        path: PathBuf,
        channel: u16,
        offset: u64,
    },
}

impl ReadError {
    /// Whether the file was merely cut off (everything before the cut is intact).
    pub fn is_truncation(&self) -> bool {
        matches!(self, ReadError::Truncated { .. })
    }
}

/// A channel as declared in the file.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    pub id: u16,
    pub schema_id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// A schema as declared in the file.
#[derive(Clone, Debug, PartialEq)]
pub struct SchemaInfo {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

#[derive(Clone, Debug)]
pub struct RecordedMessage {
    pub channel: Arc<ChannelInfo>,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// What the reader yields, in file order.
#[derive(Clone, Debug)]
pub enum Item {
    Schema(SchemaInfo),
    Channel(Arc<ChannelInfo>),
    Message(RecordedMessage),
    Metadata(mcap::records::Metadata),
    Attachment {
        name: String,
        media_type: String,
        data: Vec<u8>,
    },
}

pub struct RecordingReader {
    path: PathBuf,
    file: Box<dyn Read + Send>,
    reader: LinearReader,
    schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, Arc<ChannelInfo>>,
    offset: u64,
    messages: u64,
    finished_cleanly: bool,
    done: bool,
}

impl RecordingReader {
    pub fn open(path: &Path) -> Result<RecordingReader, ReadError> {
        let mut file = File::open(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut magic = [0u8; 8];
        let n = read_full(&mut file, &mut magic).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if n < magic.len() || magic[..] != mcap::MAGIC[..] {
            return Err(ReadError::NotMcap {
                path: path.to_path_buf(),
            });
        }
        Ok(RecordingReader::from_reader(
            path,
            Box::new(std::io::Cursor::new(magic).chain(file)),
        ))
    }

    /// Reads from any byte stream; `path` only names it in errors.
    pub fn from_reader(path: &Path, file: Box<dyn Read + Send>) -> RecordingReader {
        let options = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT);
        RecordingReader {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new_with_options(options),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            offset: 0,
            messages: 0,
            finished_cleanly: false,
            done: false,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes of the file consumed so far.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Messages yielded so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Whether the file ended with its footer and closing magic.
    pub fn finished_cleanly(&self) -> bool {
        self.finished_cleanly
    }

    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    pub fn schema(&self, id: u16) -> Option<&SchemaInfo> {
        self.schemas.get(&id)
    }

    /// The next item, `Ok(None)` at a clean end, or an error saying where and why reading
    /// stopped. After an error the reader yields nothing more.
    pub fn next_item(&mut self) -> Result<Option<Item>, ReadError> {
        if self.done {
            return Ok(None);
        }
        let result = self.advance();
        if !matches!(result, Ok(Some(_))) {
            self.done = true;
        }
        result
    }

    fn advance(&mut self) -> Result<Option<Item>, ReadError> {
        loop {
            let event = match self.reader.next_event() {
                None => {
                    self.finished_cleanly = true;
                    return Ok(None);
                }
                Some(Ok(event)) => event,
                Some(Err(mcap::McapError::UnexpectedEof)) => {
                    return Err(ReadError::Truncated {
                        path: self.path.clone(),
                        offset: self.offset,
                        messages: self.messages,
                    })
                }
                Some(Err(source)) => {
                    return Err(ReadError::Damaged {
                        path: self.path.clone(),
                        offset: self.offset,
                        messages: self.messages,
                        source,
                    })
                }
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need);
                    let n = read_full(&mut self.file, buf).map_err(|source| ReadError::Io {
                        path: self.path.clone(),
                        source,
                    })?;
                    self.reader.notify_read(n);
                    self.offset += n as u64;
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            let record = mcap::parse_record(opcode, data).map_err(|source| ReadError::Damaged {
                path: self.path.clone(),
                offset: self.offset,
                messages: self.messages,
                source,
            })?;
            let item = match record {
                Record::Schema { header, data } => {
                    let schema = SchemaInfo {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    };
                    if self.schemas.get(&schema.id) == Some(&schema) {
                        continue;
                    }
                    self.schemas.insert(schema.id, schema.clone());
                    Item::Schema(schema)
                }
                Record::Channel(c) => {
                    let (schema_name, schema_encoding) = match self.schemas.get(&c.schema_id) {
                        Some(s) => (s.name.clone(), s.encoding.clone()),
                        None => (String::new(), String::new()),
                    };
                    let channel = Arc::new(ChannelInfo {
                        id: c.id,
                        schema_id: c.schema_id,
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        schema_name,
                        schema_encoding,
                        metadata: c.metadata,
                    });
                    // The summary section repeats channels; only new ones are news.
                    if self.channels.get(&channel.id) == Some(&channel) {
                        continue;
                    }
                    self.channels.insert(channel.id, Arc::clone(&channel));
                    Item::Channel(channel)
                }
                Record::Message { header, data } => {
                    let Some(channel) = self.channels.get(&header.channel_id) else {
                        return Err(ReadError::UnknownChannel {
                            path: self.path.clone(),
                            channel: header.channel_id,
                            offset: self.offset,
                        });
                    };
                    self.messages += 1;
                    Item::Message(RecordedMessage {
                        channel: Arc::clone(channel),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: data.into_owned(),
                    })
                }
                Record::Metadata(m) => Item::Metadata(m),
                Record::Attachment { header, data, .. } => Item::Attachment {
                    name: header.name,
                    media_type: header.media_type,
                    data: data.into_owned(),
                },
                _ => continue,
            };
            return Ok(Some(item));
        }
    }
}

/// Reads until `buf` is full or the stream ends; returns the bytes read.
fn read_full(r: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}
