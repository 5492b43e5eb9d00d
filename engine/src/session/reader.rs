//! Reading a recording. A finished file opens from its summary alone (schemas, channels, chunk indexes,
//! statistics: a few kB even for an hour), so opening and seeking cost one summary read plus one chunk
//! decode, whatever the file's length. A file without a valid summary (the recorder was killed, the disk
//! filled, bytes were damaged) is scanned chunk by chunk up to its last good chunk, and the reader says
//! how much was lost. A file that is not an MCAP at all gets a clear error.

use super::bounded::{self, BoundedParseError};
use super::{to_seconds, SessionError};
use mcap::records::{op, Record};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

const MAGIC: &[u8] = mcap::MAGIC;
/// Footer record: opcode, length, summary_start, summary_offset_start, summary_crc.
const FOOTER_RECORD_LEN: u64 = 1 + 8 + 8 + 8 + 4;
/// No record this recorder writes comes near this; a larger length in a damaged file is garbage.
const MAX_RECORD_LEN: u64 = 1 << 31;

#[derive(Debug, Clone)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
}

/// Where one chunk sits and what it holds, from the chunk index (or from the scan).
#[derive(Debug, Clone)]
pub struct ChunkInfo {
    /// Offset of the chunk record (its opcode byte) in the file.
    pub offset: u64,
    /// Length of the whole record, opcode and length field included.
    pub length: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    /// Channels with messages in this chunk.
    pub channels: BTreeSet<u16>,
}

/// What a damaged file lost.
#[derive(Debug, Clone, PartialEq)]
pub struct Loss {
    /// Bytes after the last good chunk that could not be read.
    pub bytes: u64,
    /// Where the unreadable part starts.
    pub offset: u64,
    pub file_len: u64,
    /// Log time (ns) of the last message read, the start of the lost span.
    pub last_good_ns: Option<u64>,
    /// The lost span's clock times (ns) when the damaged part still says them.
    pub lost_span_ns: Option<(u64, u64)>,
    pub reason: String,
}

impl Loss {
    pub fn warning(&self, path: &Path) -> String {
        let span = match (self.lost_span_ns, self.last_good_ns) {
            (Some((a, b)), _) => format!(
                "the lost part held {:.3} .. {:.3} s of clock time",
                to_seconds(a),
                to_seconds(b)
            ),
            (None, Some(t)) => format!(
                "the lost time span is not recorded in the damaged part: it starts after {:.3} s \
                 (at most one chunk, {} s of clock time by the recorder's policy, if the file was cut \
                 by a crash)",
                to_seconds(t),
                super::CHUNK_SECONDS
            ),
            (None, None) => "no message could be read".to_string(),
        };
        format!(
            "{}: {}; read up to the last good chunk (byte {} of {}), lost {} bytes; {}",
            path.display(),
            self.reason,
            self.offset,
            self.file_len,
            self.bytes,
            span
        )
    }
}

/// One recorded message.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    pub channel: u16,
    pub log_time: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

impl RecordedMessage {
    pub fn json(&self) -> Result<serde_json::Value, serde_json::Error> {
        serde_json::from_slice(&self.data)
    }
}

/// An open recording. Cheap to share: reads are positional through one file handle.
pub struct SessionReader {
    path: PathBuf,
    file: Mutex<File>,
    file_len: u64,
    channels: BTreeMap<u16, ChannelInfo>,
    chunks: Vec<ChunkInfo>,
    counts: BTreeMap<u16, u64>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    start_ns: Option<u64>,
    end_ns: Option<u64>,
    /// True when the file was finished cleanly (summary and footer present and readable).
    finished: bool,
    loss: Option<Loss>,
}

fn corrupt(path: &Path, reason: impl Into<String>) -> SessionError {
    SessionError::Corrupt {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

impl SessionReader {
    pub fn open(path: &Path) -> Result<Arc<SessionReader>, SessionError> {
        let mut file = File::open(path).map_err(|e| SessionError::io(path, e))?;
        let file_len = file.metadata().map_err(|e| SessionError::io(path, e))?.len();
        let mut magic = [0u8; 8];
        if file_len < 8 || file.read_exact(&mut magic).is_err() {
            return Err(SessionError::NotMcap {
                path: path.display().to_string(),
                reason: format!("the file is {file_len} bytes, shorter than the MCAP magic"),
            });
        }
        if magic != MAGIC {
            return Err(SessionError::NotMcap {
                path: path.display().to_string(),
                reason: format!("it starts with {:02x?}, not the MCAP magic {:02x?}", magic, MAGIC),
            });
        }
        let mut r = SessionReader {
            path: path.to_path_buf(),
            file: Mutex::new(file),
            file_len,
            channels: BTreeMap::new(),
            chunks: Vec::new(),
            counts: BTreeMap::new(),
            metadata: BTreeMap::new(),
            start_ns: None,
            end_ns: None,
            finished: false,
            loss: None,
        };
        match r.read_summary() {
            Ok(true) => r.finished = true,
            Ok(false) | Err(_) => {
                r.reset();
                r.scan()?;
            }
        }
        Ok(Arc::new(r))
    }

    fn reset(&mut self) {
        self.channels.clear();
        self.chunks.clear();
        self.counts.clear();
        self.metadata.clear();
        self.start_ns = None;
        self.end_ns = None;
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn file_len(&self) -> u64 {
        self.file_len
    }
    pub fn finished(&self) -> bool {
        self.finished
    }
    /// What was lost, when the file was damaged or cut short.
    pub fn loss(&self) -> Option<&Loss> {
        self.loss.as_ref()
    }
    pub fn warning(&self) -> Option<String> {
        self.loss.as_ref().map(|l| l.warning(&self.path))
    }
    pub fn channels(&self) -> &BTreeMap<u16, ChannelInfo> {
        &self.channels
    }
    pub fn channel_id(&self, topic: &str) -> Option<u16> {
        self.channels.values().find(|c| c.topic == topic).map(|c| c.id)
    }
    pub fn chunks(&self) -> &[ChunkInfo] {
        &self.chunks
    }
    /// Messages per channel id.
    pub fn counts(&self) -> &BTreeMap<u16, u64> {
        &self.counts
    }
    /// The metadata records, by name (the recorder writes one named `softgrasp`).
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.metadata
    }
    /// Log times of the first and last message, ns.
    pub fn time_range_ns(&self) -> Option<(u64, u64)> {
        Some((self.start_ns?, self.end_ns?))
    }

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, SessionError> {
        if offset.checked_add(len).is_none_or(|end| end > self.file_len) {
            return Err(corrupt(
                &self.path,
                format!(
                    "a record at byte {offset} claims {len} bytes, past the end of the file ({} bytes)",
                    self.file_len
                ),
            ));
        }
        let mut f = match self.file.lock() {
            Ok(f) => f,
            Err(p) => p.into_inner(),
        };
        let mut buf = vec![0u8; len as usize];
        f.seek(SeekFrom::Start(offset))
            .and_then(|_| f.read_exact(&mut buf))
            .map_err(|e| SessionError::io(&self.path, e))?;
        Ok(buf)
    }

    /// Read the summary section through the footer. Ok(false): the file has no usable summary.
    fn read_summary(&mut self) -> Result<bool, SessionError> {
        let min = 8 + FOOTER_RECORD_LEN + 8;
        if self.file_len < min {
            return Ok(false);
        }
        let tail = self.read_at(self.file_len - FOOTER_RECORD_LEN - 8, FOOTER_RECORD_LEN + 8)?;
        if &tail[FOOTER_RECORD_LEN as usize..] != MAGIC || tail[0] != op::FOOTER {
            return Ok(false);
        }
        let footer = match mcap::read::parse_record(op::FOOTER, &tail[9..FOOTER_RECORD_LEN as usize]) {
            Ok(Record::Footer(f)) => f,
            _ => return Ok(false),
        };
        let summary_end = self.file_len - FOOTER_RECORD_LEN - 8;
        if footer.summary_start == 0 || footer.summary_start < 8 || footer.summary_start > summary_end {
            return Ok(false);
        }
        let summary = self.read_at(footer.summary_start, summary_end - footer.summary_start)?;
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        let mut channels = Vec::new();
        let mut stats = None;
        let mut metadata_indexes = Vec::new();
        let mut pos = 0usize;
        while pos < summary.len() {
            let (opcode, body, next) = split_record(&summary, pos).ok_or_else(|| {
                corrupt(
                    &self.path,
                    format!(
                        "summary record at byte {} is cut",
                        footer.summary_start + pos as u64
                    ),
                )
            })?;
            pos = next;
            match bounded::parse_record(opcode, body) {
                Ok(Record::Schema { header, data }) => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                Ok(Record::Channel(c)) => channels.push(c),
                Ok(Record::ChunkIndex(ci)) => self.chunks.push(ChunkInfo {
                    offset: ci.chunk_start_offset,
                    length: ci.chunk_length,
                    start_ns: ci.message_start_time,
                    end_ns: ci.message_end_time,
                    channels: ci.message_index_offsets.keys().copied().collect(),
                }),
                Ok(Record::Statistics(s)) => stats = Some(s),
                Ok(Record::MetadataIndex(m)) => metadata_indexes.push(m),
                Ok(_) => {}
                Err(e) => return Err(corrupt(&self.path, format!("summary: {e}"))),
            }
        }
        let Some(stats) = stats else { return Ok(false) };
        for c in channels {
            let (schema_name, schema_encoding, schema) =
                schemas.get(&c.schema_id).cloned().unwrap_or_default();
            self.channels.insert(
                c.id,
                ChannelInfo {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name,
                    schema_encoding,
                    schema,
                },
            );
        }
        self.counts = stats.channel_message_counts.clone();
        if stats.message_count > 0 {
            self.start_ns = Some(stats.message_start_time);
            self.end_ns = Some(stats.message_end_time);
        }
        self.chunks.sort_by_key(|c| (c.start_ns, c.offset));
        for m in metadata_indexes {
            let rec = self.read_at(m.offset, m.length)?;
            if let Some((opcode, body, _)) = split_record(&rec, 0) {
                if let Ok(Record::Metadata(md)) = bounded::parse_record(opcode, body) {
                    self.metadata.insert(md.name, md.metadata);
                }
            }
        }
        Ok(true)
    }

    /// Read the data section record by record, up to the first record that cannot be read.
    fn scan(&mut self) -> Result<(), SessionError> {
        let mut pos = 8u64;
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        let mut raw_channels: BTreeMap<u16, mcap::records::Channel> = BTreeMap::new();
        let mut stop: Option<(String, Option<(u64, u64)>)> = None;
        while pos < self.file_len {
            if self.file_len - pos < 9 {
                stop = Some((
                    "the file ends inside a record header (it was cut short)".into(),
                    None,
                ));
                break;
            }
            let head = self.read_at(pos, 9)?;
            let opcode = head[0];
            let len = u64::from_le_bytes([
                head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
            ]);
            if opcode == 0 || len > MAX_RECORD_LEN {
                stop = Some((
                    format!("unreadable record at byte {pos} (opcode {opcode:#04x}, length {len})"),
                    None,
                ));
                break;
            }
            if len > self.file_len - pos - 9 {
                // A chunk's header (times, sizes) is written last by the recorder: a chunk cut here
                // still has placeholder zeros, so its time span is unknown.
                stop = Some((
                    "the file ends inside a record (it was cut short, e.g. by a crash)".into(),
                    None,
                ));
                break;
            }
            let body = self.read_at(pos + 9, len)?;
            let record = match bounded::parse_record(opcode, &body) {
                Ok(r) => r,
                Err(e) => {
                    stop = Some((format!("record at byte {pos} is damaged: {e}"), None));
                    break;
                }
            };
            match record {
                Record::Chunk { header, .. } => {
                    let span = (header.message_start_time, header.message_end_time);
                    let span = (span.1 > 0).then_some(span);
                    match decode_chunk(&head, &body) {
                        Ok(dc) => {
                            for (id, s) in dc.schemas {
                                schemas.insert(id, s);
                            }
                            for c in dc.channels {
                                raw_channels.insert(c.id, c);
                            }
                            if let (Some(a), Some(b)) = (dc.start, dc.end) {
                                self.start_ns = Some(self.start_ns.map_or(a, |s| s.min(a)));
                                self.end_ns = Some(self.end_ns.map_or(b, |e| e.max(b)));
                                for (ch, n) in &dc.counts {
                                    *self.counts.entry(*ch).or_insert(0) += n;
                                }
                                self.chunks.push(ChunkInfo {
                                    offset: pos,
                                    length: 9 + len,
                                    start_ns: a,
                                    end_ns: b,
                                    channels: dc.counts.keys().copied().collect(),
                                });
                            }
                        }
                        Err(e) => {
                            stop = Some((format!("chunk at byte {pos} is damaged: {e}"), span));
                            break;
                        }
                    }
                }
                Record::Schema { header, data } => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                Record::Channel(c) => {
                    raw_channels.insert(c.id, c);
                }
                Record::Metadata(m) => {
                    self.metadata.insert(m.name, m.metadata);
                }
                Record::DataEnd(_) | Record::Footer(_) => {
                    pos += 9 + len;
                    break;
                }
                _ => {}
            }
            pos += 9 + len;
        }
        for (id, c) in raw_channels {
            let (schema_name, schema_encoding, schema) =
                schemas.get(&c.schema_id).cloned().unwrap_or_default();
            self.channels.insert(
                id,
                ChannelInfo {
                    id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name,
                    schema_encoding,
                    schema,
                },
            );
        }
        self.chunks.sort_by_key(|c| (c.start_ns, c.offset));
        let reason = match stop {
            Some(s) => Some(s),
            // Every record read, but no summary: the writer never finished (or its summary is bad).
            None => Some((
                if pos >= self.file_len {
                    "the file has no summary (the recording was not finished)".into()
                } else {
                    "the summary is damaged".into()
                },
                None,
            )),
        };
        if let Some((reason, lost_span_ns)) = reason {
            let offset = pos.min(self.file_len);
            self.loss = Some(Loss {
                bytes: self.file_len - offset,
                offset,
                file_len: self.file_len,
                last_good_ns: self.end_ns,
                lost_span_ns,
                reason,
            });
        }
        Ok(())
    }

    /// All messages of chunk `index`, in log-time order (file order among equal times).
    pub fn read_chunk(&self, index: usize) -> Result<Vec<RecordedMessage>, SessionError> {
        let Some(c) = self.chunks.get(index) else {
            return Ok(Vec::new());
        };
        let rec = self.read_at(c.offset, c.length)?;
        if rec.len() < 9 || rec[0] != op::CHUNK {
            return Err(corrupt(&self.path, format!("byte {} is not a chunk", c.offset)));
        }
        let dc = decode_chunk(&rec[..9], &rec[9..])
            .map_err(|e| corrupt(&self.path, format!("chunk at byte {}: {e}", c.offset)))?;
        let mut m = dc.messages;
        m.sort_by_key(|m| m.log_time);
        Ok(m)
    }

    /// Index of the first chunk that may hold messages at or after `t_ns`.
    pub fn chunk_at(&self, t_ns: u64) -> usize {
        self.chunks.partition_point(|c| c.end_ns < t_ns)
    }

    /// The latest message on `channel` with log time <= `t_ns`, walking back from the chunk at `t_ns`
    /// through the chunk indexes (only chunks that hold the channel are decoded).
    pub fn latest_at_or_before(
        &self,
        channel: u16,
        t_ns: u64,
    ) -> Result<Option<RecordedMessage>, SessionError> {
        let mut i = self.chunks.partition_point(|c| c.start_ns <= t_ns);
        while i > 0 {
            i -= 1;
            if !self.chunks[i].channels.contains(&channel) {
                continue;
            }
            let msgs = self.read_chunk(i)?;
            if let Some(m) = msgs
                .into_iter()
                .rev()
                .find(|m| m.channel == channel && m.log_time <= t_ns)
            {
                return Ok(Some(m));
            }
        }
        Ok(None)
    }

    /// Every message in log-time order (chunk by chunk), stopping at the first damaged chunk.
    pub fn for_each_message(
        &self,
        mut f: impl FnMut(&ChannelInfo, &RecordedMessage) -> Result<(), SessionError>,
    ) -> Result<(), SessionError> {
        for i in 0..self.chunks.len() {
            for m in self.read_chunk(i)? {
                if let Some(c) = self.channels.get(&m.channel) {
                    f(c, &m)?;
                }
            }
        }
        Ok(())
    }
}

/// (opcode, body, offset after the record) of the record at `pos` in `buf`.
fn split_record(buf: &[u8], pos: usize) -> Option<(u8, &[u8], usize)> {
    let head = buf.get(pos..pos + 9)?;
    let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
    let start = pos + 9;
    let end = start.checked_add(usize::try_from(len).ok()?)?;
    Some((head[0], buf.get(start..end)?, end))
}

/// (schema id, (name, encoding, data)) pairs, in file order.
#[allow(clippy::type_complexity)]
struct DecodedChunk {
    schemas: Vec<(u16, (String, String, Vec<u8>))>,
    channels: Vec<mcap::records::Channel>,
    messages: Vec<RecordedMessage>,
    counts: BTreeMap<u16, u64>,
    start: Option<u64>,
    end: Option<u64>,
}

/// Decode one chunk record (`head`: opcode and length; `body`). The chunk's CRC is checked before any
/// record inside is parsed, and lengths are capped, so damaged bytes give an error, never a wild
/// allocation.
fn decode_chunk(head: &[u8], body: &[u8]) -> Result<DecodedChunk, BoundedParseError> {
    let mut out = DecodedChunk {
        schemas: Vec::new(),
        channels: Vec::new(),
        messages: Vec::new(),
        counts: BTreeMap::new(),
        start: None,
        end: None,
    };
    bounded::check_chunk_sizes(body, MAX_RECORD_LEN)?;
    let mut lr = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_LEN as usize),
    );
    let mut input: &[u8] = head;
    let mut rest: &[u8] = body;
    let mut records = Vec::new();
    while let Some(ev) = lr.next_event() {
        match ev? {
            mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                if input.is_empty() {
                    std::mem::swap(&mut input, &mut rest);
                }
                let n = need.min(input.len());
                lr.insert(n).copy_from_slice(&input[..n]);
                lr.notify_read(n);
                input = &input[n..];
            }
            mcap::sans_io::LinearReadEvent::Record { data, opcode } => {
                records.push(bounded::parse_record(opcode, data)?.into_owned());
            }
        }
    }
    for r in records {
        match r {
            Record::Message { header, data } => {
                out.start = Some(out.start.map_or(header.log_time, |s| s.min(header.log_time)));
                out.end = Some(out.end.map_or(header.log_time, |e| e.max(header.log_time)));
                *out.counts.entry(header.channel_id).or_insert(0) += 1;
                out.messages.push(RecordedMessage {
                    channel: header.channel_id,
                    log_time: header.log_time,
                    sequence: header.sequence,
                    data: data.into_owned(),
                });
            }
            Record::Schema { header, data } => {
                out.schemas
                    .push((header.id, (header.name, header.encoding, data.into_owned())));
            }
            Record::Channel(c) => out.channels.push(c),
            _ => {}
        }
    }
    Ok(out)
}
