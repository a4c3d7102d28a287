//! Reading a recording back, complete or not: a file whose writer was killed has no summary and
//! no footer, and may end inside a chunk. [`scan`] reads it from the front, record by record (the
//! `mcap` crate's linear reader with chunks flattened, not its summary-based reader, which needs
//! the footer), and stops at the first record that is not whole; every chunk before it was
//! closed and flushed by the writer and is complete. [`repair`] writes what was read as a
//! complete file with its summary, which every reader accepts.

use super::RecordingError;
use mcap::read::{ChunkFlattener, Options};
use mcap::records::{MessageHeader, Metadata, Record};
use mcap::{Attachment, WriteOptions, Writer};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaRecord {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelRecord {
    pub topic: String,
    pub schema_id: u16,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MessageRecord {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AttachmentRecord {
    pub log_time: u64,
    pub create_time: u64,
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// Everything a recording holds, in file order.
#[derive(Clone, Debug, Default)]
pub struct Contents {
    pub schemas: BTreeMap<u16, SchemaRecord>,
    pub channels: BTreeMap<u16, ChannelRecord>,
    pub messages: Vec<MessageRecord>,
    pub attachments: Vec<AttachmentRecord>,
    pub metadata: Vec<Metadata>,
    /// Why reading stopped before the footer: `None` for a complete file.
    pub damage: Option<String>,
}

/// Of one topic: its message count and log-time range (ns).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicStats {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

impl Contents {
    pub fn is_complete(&self) -> bool {
        self.damage.is_none()
    }

    pub fn topic_of(&self, m: &MessageRecord) -> Option<&str> {
        self.channels.get(&m.channel_id).map(|c| c.topic.as_str())
    }

    /// The messages of `topic`, in file order.
    pub fn messages_on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a MessageRecord> {
        self.messages
            .iter()
            .filter(move |m| self.topic_of(m) == Some(topic))
    }

    pub fn attachment(&self, name: &str) -> Option<&AttachmentRecord> {
        self.attachments.iter().find(|a| a.name == name)
    }

    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|m| m.name == name)
            .map(|m| &m.metadata)
    }

    /// Each channel with messages or not, in channel order.
    pub fn topics(&self) -> Vec<TopicStats> {
        let mut stats: BTreeMap<u16, TopicStats> = self
            .channels
            .iter()
            .map(|(id, c)| {
                let schema = self
                    .schemas
                    .get(&c.schema_id)
                    .map_or_else(String::new, |s| s.name.clone());
                let s = TopicStats {
                    topic: c.topic.clone(),
                    schema,
                    messages: 0,
                    first_ns: u64::MAX,
                    last_ns: 0,
                };
                (*id, s)
            })
            .collect();
        for m in &self.messages {
            if let Some(s) = stats.get_mut(&m.channel_id) {
                s.messages += 1;
                s.first_ns = s.first_ns.min(m.log_time);
                s.last_ns = s.last_ns.max(m.log_time);
            }
        }
        stats.into_values().collect()
    }

    /// The log-time range of all messages (ns), if there are any.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        let first = self.messages.iter().map(|m| m.log_time).min()?;
        let last = self.messages.iter().map(|m| m.log_time).max()?;
        Some((first, last))
    }
}

/// Reads `path` as far as it is whole. A file that is not MCAP is an error; a file cut short is
/// not (its [`Contents::damage`] says where it ends).
pub fn scan(path: &Path) -> Result<Contents, RecordingError> {
    let err = |why: String| RecordingError::Read {
        path: path.display().to_string(),
        why,
    };
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read it: {e}")))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(err("not an MCAP file (no MCAP magic at its start)".into()));
    }
    let mut contents = Contents::default();
    let mut ended = false;
    let records = ChunkFlattener::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| err(format!("not readable as MCAP: {e}")))?;
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                contents.damage = Some(format!(
                    "cut short after {} messages: {e}",
                    contents.messages.len()
                ));
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                contents.schemas.insert(
                    header.id,
                    SchemaRecord {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Record::Channel(c) => {
                contents.channels.insert(
                    c.id,
                    ChannelRecord {
                        topic: c.topic,
                        schema_id: c.schema_id,
                        message_encoding: c.message_encoding,
                        metadata: c.metadata,
                    },
                );
            }
            Record::Message { header, data } => contents.messages.push(MessageRecord {
                channel_id: header.channel_id,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: data.into_owned(),
            }),
            Record::Attachment { header, data, .. } => {
                contents.attachments.push(AttachmentRecord {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data: data.into_owned(),
                })
            }
            Record::Metadata(m) => contents.metadata.push(m),
            Record::Footer(_) => ended = true,
            _ => {}
        }
    }
    if !ended && contents.damage.is_none() {
        contents.damage = Some(format!(
            "no footer: cut short after {} messages",
            contents.messages.len()
        ));
    }
    if ended && !bytes.ends_with(mcap::MAGIC) {
        contents.damage = Some("no MCAP magic after its footer".into());
    }
    Ok(contents)
}

/// Writes `contents` to `out` as a complete recording (chunked and compressed as the recorder
/// writes, with its summary and footer).
pub fn repair(contents: &Contents, out: &Path) -> Result<u64, RecordingError> {
    let err = |why: String| RecordingError::Write {
        path: out.display().to_string(),
        why,
    };
    let mcap_err = |e: mcap::McapError| err(super::writer::mcap_err(e));
    let file = std::fs::File::create(out).map_err(|e| err(format!("cannot create it: {e}")))?;
    let options = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(format!(
            "harvester {} (repaired)",
            env!("CARGO_PKG_VERSION")
        ));
    let mut w = Writer::with_options(std::io::BufWriter::new(file), options).map_err(mcap_err)?;
    for (id, s) in &contents.schemas {
        w.add_schema_with_id(*id, &s.name, &s.encoding, &s.data)
            .map_err(mcap_err)?;
    }
    for (id, c) in &contents.channels {
        w.add_channel_with_id(*id, c.schema_id, &c.topic, &c.message_encoding, &c.metadata)
            .map_err(mcap_err)?;
    }
    for m in &contents.messages {
        let header = MessageHeader {
            channel_id: m.channel_id,
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&header, &m.data)
            .map_err(mcap_err)?;
    }
    for a in &contents.attachments {
        w.attach(&Attachment {
            log_time: a.log_time,
            create_time: a.create_time,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: a.data.as_slice().into(),
        })
        .map_err(mcap_err)?;
    }
    for m in &contents.metadata {
        w.write_metadata(m).map_err(mcap_err)?;
    }
    w.finish().map_err(mcap_err)?;
    drop(w);
    Ok(std::fs::metadata(out).map_or(0, |m| m.len()))
}
