//! The recording format: what `cellscope record` and the cell's recorder write, and how every
//! reader (`replay`, `plot`, `info`) gets the samples back.
//!
//! An MCAP file with compressed chunks (zstd by default, lz4 or none on request), written whole
//! chunk by chunk, so a file cut short (a recorder killed) is readable up to its last complete
//! chunk. Every sample is stored once, as it crossed shared memory:
//!
//! - a fixed-size message on `<service>/raw` (`message_encoding = "sandcell/raw"`, schema = the
//!   wire type's name and layout), which `replay` publishes again byte for byte, stamps
//!   included; beside it `<service>`, a JSON view for viewers (Foxglove plots any field) of
//!   every sample of the low-rate topics and of one sample per [`VIEW_PERIOD_NS`] of cell time
//!   of the 1 kHz streams, as `echo --json` prints it;
//! - a cloud on `<service>` as a whole `foxglove.PointCloud` (JSON, x, y, z, intensity as
//!   float32, the wire layout of a point, so its `data` is the points' bytes) with the cloud's
//!   wire header in `sandcell_header` (base64): Foxglove's 3D panel shows it and `replay` gets
//!   the sample back from it;
//! - a trajectory on `<service>/raw` (header and waypoints) and its summary on `<service>`.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use anyhow::Context as _;
use base64::Engine as _;
use sandcell_ipc::Domain;
use sandcell_ipc::describe::{Describe, DescribeSlice, point_cloud, point_cloud_schema};
use sandcell_ipc::msg::{CloudHeader, Point, Stamped, Wire, slice_bytes, slice_from_bytes};
use sandcell_ipc::runtime::{create_node, mono_now_ns};
use serde_json::{Value, json};

use crate::topics::with_topic;

/// The message encoding of the raw channels.
pub const RAW_ENCODING: &str = "sandcell/raw";
/// Channel metadata naming how a JSON channel carries its samples' bytes (a cloud's).
const CARRIES: &str = "sandcell.carries";
/// [`CARRIES`] of a cloud channel: the header in `sandcell_header`, the points in `data`.
const CLOUD_CARRIES: &str = "foxglove.PointCloud data + sandcell_header";
/// The 1 kHz streams' JSON views keep one sample per this much cell time (50 Hz).
pub const VIEW_PERIOD_NS: u64 = 20_000_000;
/// A subscriber's buffer on the 1 kHz streams: 8 s of real time, 170 ms of lockstep at 48×.
const STREAM_BUFFER: usize = 8192;
/// How long the drain sleeps between rounds: a sixth of a stream buffer at 48×, and few enough
/// wake-ups not to disturb a lockstep cell's spinning hand-off.
const DRAIN_PERIOD: Duration = Duration::from_millis(10);
/// zstd's level: 1 writes the cell's samples 6–7 % larger than level 3 in two thirds of the
/// time (docs/benchmarks.md, Recording a batch); on a busy cell PC that CPU is the 1 kHz loop's.
const ZSTD_LEVEL: u32 = 1;

/// How chunks are compressed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Compression {
    /// zstd, as rosbag2 and Foxglove write: the default.
    #[default]
    Zstd,
    /// lz4: faster, larger.
    Lz4,
    /// None.
    None,
}

impl Compression {
    /// The name on the command line and in the cell config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Zstd => "zstd",
            Self::Lz4 => "lz4",
            Self::None => "none",
        }
    }

    /// The compression named `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Zstd, Self::Lz4, Self::None].into_iter().find(|c| c.name() == name)
    }

    fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Self::Zstd => Some(mcap::Compression::Zstd),
            Self::Lz4 => Some(mcap::Compression::Lz4),
            Self::None => None,
        }
    }
}

/// How a sample is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// A fixed-size message: raw channel and JSON view.
    Fixed,
    /// A cloud: one `foxglove.PointCloud` channel.
    Cloud,
    /// Another header-and-slice message: raw channel and JSON summary.
    Slice,
}

/// A sample taken from shared memory, on its way to the file.
#[derive(Debug)]
pub struct Entry {
    /// The service.
    pub service: &'static str,
    kind: Kind,
    /// Its JSON view keeps one sample per [`VIEW_PERIOD_NS`].
    thinned: bool,
    wire_type: &'static str,
    element_type: Option<&'static str>,
    /// The stamp's sequence number.
    pub seq: u64,
    publish_mono_ns: u64,
    received_mono_ns: u64,
    /// The sample's bytes (a slice message: u32 header length, header, elements).
    raw: Vec<u8>,
    /// The JSON view, when this sample has one (a cloud's is made when it is written).
    view: Option<Value>,
}

impl Entry {
    /// The sample's size in bytes.
    pub fn raw_len(&self) -> usize {
        self.raw.len()
    }
}

/// Per service: the samples taken and the sequence gaps seen (per publisher).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Taken {
    /// Samples taken.
    pub samples: u64,
    /// Samples missing between consecutive sequence numbers of one publisher.
    pub missing: u64,
}

/// Takes the samples of a set of topics from shared memory on a thread of its own, so that
/// compressing and writing never delays the taking: a 1 kHz stream's buffer holds
/// `STREAM_BUFFER` samples, and the drain empties every buffer every `DRAIN_PERIOD`.
#[derive(Debug)]
pub struct Drain {
    batches: crossbeam_channel::Receiver<Vec<Entry>>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<BTreeMap<&'static str, Taken>>>>,
    stop: Arc<AtomicBool>,
    missing: Arc<std::sync::atomic::AtomicU64>,
}

/// Drains one subscription into the batch; returns the missing samples it saw.
type Source = Box<dyn FnMut(&mut Vec<Entry>) -> anyhow::Result<u64>>;

impl Drain {
    /// Subscribes to `services` (every topic of the cell if empty) in `domain` and starts
    /// draining them. Returns once every subscription is made.
    pub fn start(domain: &Domain, node_name: &str, services: &[String]) -> anyhow::Result<Self> {
        let names: Vec<String> = if services.is_empty() {
            crate::topics::all().into_iter().map(str::to_owned).collect()
        } else {
            services.to_vec()
        };
        let (ready_tx, ready_rx) = crossbeam_channel::bounded::<anyhow::Result<()>>(1);
        let (tx, batches) = crossbeam_channel::unbounded();
        let stop = Arc::new(AtomicBool::new(false));
        let missing = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let (domain, node_name, thread_stop) = (domain.clone(), node_name.to_owned(), stop.clone());
        let thread_missing = missing.clone();
        let thread = std::thread::Builder::new().name("drain".into()).spawn(move || {
            let subscribed = (|| -> anyhow::Result<_> {
                let node = create_node(&node_name, &domain)?;
                let sources = names
                    .iter()
                    .map(|name| source(&node, name))
                    .collect::<anyhow::Result<Vec<_>>>()?;
                Ok((node, sources))
            })();
            let (_node, mut sources) = match subscribed {
                Ok(ok) => {
                    let _ = ready_tx.send(Ok(()));
                    ok
                }
                Err(error) => {
                    let _ = ready_tx.send(Err(error));
                    return Ok(BTreeMap::new());
                }
            };
            let mut taken: BTreeMap<&'static str, Taken> = BTreeMap::new();
            loop {
                // The last round after the stop takes what came before it.
                let last = thread_stop.load(Ordering::Relaxed);
                let mut batch = Vec::new();
                for source in &mut sources {
                    let before = batch.len();
                    let missing = source(&mut batch)?;
                    if let Some(entry) = batch.get(before) {
                        let t = taken.entry(entry.service).or_default();
                        t.samples += (batch.len() - before) as u64;
                        t.missing += missing;
                        thread_missing.fetch_add(missing, Ordering::Relaxed);
                    }
                }
                if !batch.is_empty() && tx.send(batch).is_err() {
                    break;
                }
                if last {
                    break;
                }
                std::thread::sleep(DRAIN_PERIOD);
            }
            Ok(taken)
        })?;
        ready_rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the drain thread ended before subscribing"))??;
        Ok(Self { batches, thread: Some(thread), stop, missing })
    }

    /// Samples lost so far (sequence gaps: a buffer overflowed before the drain emptied it).
    pub fn missing(&self) -> u64 {
        self.missing.load(Ordering::Relaxed)
    }

    /// The next batch of samples, waiting up to `timeout`.
    pub fn next(&self, timeout: Duration) -> Option<Vec<Entry>> {
        self.batches.recv_timeout(timeout).ok()
    }

    /// Stops taking samples; the batches already taken stay to be read with
    /// [`Drain::remaining`].
    pub fn stop(&mut self) -> anyhow::Result<BTreeMap<&'static str, Taken>> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(thread) => {
                thread.join().map_err(|_| anyhow::anyhow!("the drain thread panicked"))?
            }
            None => Ok(BTreeMap::new()),
        }
    }

    /// Every batch taken and not yet read.
    pub fn remaining(&self) -> Vec<Vec<Entry>> {
        self.batches.try_iter().collect()
    }
}

impl Drop for Drain {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// Whether a topic's JSON view keeps every sample or one per [`VIEW_PERIOD_NS`].
fn thinned(qos: &sandcell_ipc::services::PubSubQos) -> bool {
    *qos == sandcell_ipc::services::STREAM_QOS
}

fn source(node: &sandcell_ipc::port::CellNode, name: &str) -> anyhow::Result<Source> {
    with_topic!(
        name,
        |topic| {
            let thin = thinned(&topic.qos);
            let rx = topic.receiver(node, if thin { STREAM_BUFFER } else { 1024 })?;
            let service = topic.name;
            let wire_type = topic_type(topic);
            let mut last_seq: BTreeMap<u128, u64> = BTreeMap::new();
            let mut last_view: Option<u64> = None;
            Box::new(move |out: &mut Vec<Entry>| {
                let mut missing = 0;
                while let Some(sample) = rx.receive()? {
                    let value = *sample.payload();
                    let stamp = *value.stamp();
                    let previous = last_seq.insert(rx.publisher_id(&sample), stamp.seq);
                    if let Some(previous) = previous
                        && stamp.seq > previous + 1
                    {
                        missing += stamp.seq - previous - 1;
                    }
                    // The first sample of every VIEW_PERIOD_NS of cell time.
                    let bucket = stamp.cell_time_ns / VIEW_PERIOD_NS;
                    let due = !thin || last_view != Some(bucket);
                    last_view = Some(bucket);
                    out.push(Entry {
                        service,
                        kind: Kind::Fixed,
                        thinned: thin,
                        wire_type,
                        element_type: None,
                        seq: stamp.seq,
                        publish_mono_ns: stamp.publish_mono_ns,
                        received_mono_ns: mono_now_ns(),
                        raw: value.as_bytes().to_vec(),
                        view: due.then(|| value.json()),
                    });
                }
                Ok(missing)
            }) as Source
        },
        |topic| {
            let rx = topic.receiver(node, 4)?;
            let service = topic.name;
            let (wire_type, element_type) = slice_types(topic);
            let kind = if element_type == Point::wire_name() { Kind::Cloud } else { Kind::Slice };
            Box::new(move |out: &mut Vec<Entry>| {
                while let Some(sample) = rx.receive()? {
                    let header = *sample.user_header();
                    let elements = sample.payload();
                    let header_bytes = header.as_bytes();
                    let mut raw =
                        Vec::with_capacity(4 + header_bytes.len() + size_of_val(elements));
                    raw.extend_from_slice(&(header_bytes.len() as u32).to_le_bytes());
                    raw.extend_from_slice(header_bytes);
                    raw.extend_from_slice(slice_bytes(elements));
                    let stamp = *header.stamp();
                    out.push(Entry {
                        service,
                        kind,
                        thinned: false,
                        wire_type,
                        element_type: Some(element_type),
                        seq: stamp.seq,
                        publish_mono_ns: stamp.publish_mono_ns,
                        received_mono_ns: mono_now_ns(),
                        raw,
                        view: (kind == Kind::Slice).then(|| header.json(elements)),
                    });
                }
                Ok(0u64)
            }) as Source
        }
    )
}

pub(crate) fn topic_type<T: Wire>(_topic: &sandcell_ipc::services::Topic<T>) -> &'static str {
    T::wire_name()
}

pub(crate) fn slice_types<H: Wire, P: Wire>(
    _topic: &sandcell_ipc::services::SliceTopic<H, P>,
) -> (&'static str, &'static str) {
    (H::wire_name(), P::wire_name())
}

/// Wall-clock time, ns since the Unix epoch.
pub fn wall_now_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Channel ids of one service in one file.
#[derive(Debug, Clone, Copy)]
struct Channels {
    raw: Option<u16>,
    view: u16,
}

/// One recording file being written.
pub struct RecordingFile {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    path: PathBuf,
    channels: BTreeMap<&'static str, Channels>,
    /// Samples written, per service.
    written: BTreeMap<&'static str, u64>,
    /// Wall time = `wall0 + (mono − mono0)`.
    mono0: u64,
    wall0: u64,
}

impl std::fmt::Debug for RecordingFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingFile").field("path", &self.path).finish_non_exhaustive()
    }
}

impl RecordingFile {
    /// Creates `path`, replacing a file there (the recorder picks a free name, `cellscope
    /// record -o` the one it is given), with `metadata` as its `sandcell` metadata record.
    pub fn create(
        path: &Path,
        compression: Compression,
        metadata: &BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create the recording {}", path.display()))?;
        // Chunks are built in memory and written whole: a file cut short ends after its last
        // complete chunk (at most one chunk, about 4 MiB of samples, is lost).
        let mut writer = mcap::WriteOptions::new()
            .compression(compression.mcap())
            .compression_level(if compression == Compression::Zstd { ZSTD_LEVEL } else { 0 })
            // On the writer's own thread: zstd's workers would take CPU from the 1 kHz loop.
            .compression_threads(0)
            .chunk_size(Some(4 << 20))
            .disable_seeking(true)
            .profile("sandcell")
            .library(concat!("sandcell ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("cannot start the recording {}", path.display()))?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "sandcell".to_owned(),
            metadata: metadata.clone(),
        })?;
        Ok(Self {
            writer,
            path: path.to_owned(),
            channels: BTreeMap::new(),
            written: BTreeMap::new(),
            mono0: mono_now_ns(),
            wall0: wall_now_ns(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn channels_of(&mut self, entry: &Entry) -> anyhow::Result<Channels> {
        if let Some(channels) = self.channels.get(entry.service) {
            return Ok(*channels);
        }
        let mut metadata = BTreeMap::new();
        metadata.insert("sandcell.service".to_owned(), entry.service.to_owned());
        metadata.insert("sandcell.type".to_owned(), entry.wire_type.to_owned());
        if let Some(element) = entry.element_type {
            metadata.insert("sandcell.element".to_owned(), element.to_owned());
        }
        let channels = match entry.kind {
            Kind::Cloud => {
                let schema = point_cloud_schema().to_string();
                let id = self.writer.add_schema(
                    "foxglove.PointCloud",
                    "jsonschema",
                    schema.as_bytes(),
                )?;
                let mut metadata = metadata;
                metadata.insert(CARRIES.to_owned(), CLOUD_CARRIES.to_owned());
                Channels {
                    raw: None,
                    view: self.writer.add_channel(id, entry.service, "json", &metadata)?,
                }
            }
            Kind::Fixed | Kind::Slice => {
                let layout = match entry.element_type {
                    Some(element) => format!(
                        "little-endian repr(C): u32 header length, the {} header, then [{element}]",
                        entry.wire_type
                    ),
                    None => format!("little-endian repr(C) {}", entry.wire_type),
                };
                let raw_schema = self.writer.add_schema(
                    entry.wire_type,
                    "sandcell/layout",
                    layout.as_bytes(),
                )?;
                let raw = self.writer.add_channel(
                    raw_schema,
                    &format!("{}/raw", entry.service),
                    RAW_ENCODING,
                    &metadata,
                )?;
                let mut view_metadata = BTreeMap::new();
                view_metadata.insert("sandcell.service".to_owned(), entry.service.to_owned());
                if entry.thinned {
                    view_metadata.insert(
                        "sandcell.view_period_ms".to_owned(),
                        (VIEW_PERIOD_NS / 1_000_000).to_string(),
                    );
                }
                let view =
                    json_channel(&mut self.writer, entry.service, entry.wire_type, &view_metadata)?;
                Channels { raw: Some(raw), view }
            }
        };
        self.channels.insert(entry.service, channels);
        Ok(channels)
    }

    /// Writes one sample.
    pub fn write(&mut self, entry: &Entry) -> anyhow::Result<()> {
        let channels = self.channels_of(entry)?;
        let log_time = self.wall0 + entry.received_mono_ns.saturating_sub(self.mono0);
        let publish_time =
            log_time.saturating_sub(entry.received_mono_ns.saturating_sub(entry.publish_mono_ns));
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: entry.seq as u32,
            log_time,
            publish_time,
        };
        if let Some(raw) = channels.raw {
            self.writer.write_to_known_channel(&header(raw), &entry.raw)?;
        }
        match (&entry.view, entry.kind) {
            (Some(view), _) => self
                .writer
                .write_to_known_channel(&header(channels.view), view.to_string().as_bytes())?,
            (None, Kind::Cloud) => {
                let cloud = cloud_view(&entry.raw).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: a damaged cloud ({} bytes)",
                        entry.service,
                        entry.raw.len()
                    )
                })?;
                self.writer.write_to_known_channel(&header(channels.view), cloud.as_bytes())?
            }
            (None, _) => {}
        }
        *self.written.entry(entry.service).or_default() += 1;
        Ok(())
    }

    /// Bytes on disk so far (chunks written).
    pub fn bytes_on_disk(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }

    /// Writes the last chunk, the summary and the index; the samples written per service.
    pub fn finish(mut self) -> anyhow::Result<BTreeMap<&'static str, u64>> {
        self.writer
            .finish()
            .with_context(|| format!("cannot finish the recording {}", self.path.display()))?;
        let mut inner = self.writer.into_inner();
        inner.flush()?;
        Ok(std::mem::take(&mut self.written))
    }
}

/// A cloud's raw bytes as a `foxglove.PointCloud` with its wire header.
fn cloud_view(raw: &[u8]) -> Option<String> {
    let (header_bytes, points) = split_slice(raw)?;
    let header = CloudHeader::from_bytes(header_bytes)?;
    let points: Vec<Point> = slice_from_bytes(points)?;
    let mut view = point_cloud(&header, &points);
    view["sandcell_header"] = json!(base64::engine::general_purpose::STANDARD.encode(header_bytes));
    Some(view.to_string())
}

/// A slice message's raw bytes: (header, elements).
pub fn split_slice(raw: &[u8]) -> Option<(&[u8], &[u8])> {
    let len = raw.get(..4)?;
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    Some((raw.get(4..4 + len)?, raw.get(4 + len..)?))
}

/// A recorded sample, as it crossed shared memory.
#[derive(Debug)]
pub struct RawSample<'a> {
    /// The service.
    pub service: &'a str,
    /// The wire type (a slice message's header type).
    pub wire_type: &'a str,
    /// The sample's bytes (a slice message: u32 header length, header, elements).
    pub bytes: Cow<'a, [u8]>,
    /// When it was taken, ns since the Unix epoch.
    pub log_time: u64,
    /// Its sequence number (the low 32 bits).
    pub sequence: u32,
}

/// The sample a message carries, if it carries one (raw channels and clouds; not the views).
pub fn raw_sample<'a>(message: &'a mcap::Message<'a>) -> anyhow::Result<Option<RawSample<'a>>> {
    let metadata = &message.channel.metadata;
    let Some(service) = metadata.get("sandcell.service") else { return Ok(None) };
    let wire_type = metadata.get("sandcell.type").map_or("", String::as_str);
    let bytes = if message.channel.message_encoding == RAW_ENCODING {
        Cow::Borrowed(&message.data[..])
    } else if metadata.get(CARRIES).map(String::as_str) == Some(CLOUD_CARRIES) {
        let cloud: Value = serde_json::from_slice(&message.data)
            .with_context(|| format!("a {service} message is not JSON"))?;
        let field = |name: &str| {
            cloud[name]
                .as_str()
                .and_then(|s| base64::engine::general_purpose::STANDARD.decode(s).ok())
                .ok_or_else(|| anyhow::anyhow!("a {service} message has no base64 {name}"))
        };
        let (header, points) = (field("sandcell_header")?, field("data")?);
        let mut raw = Vec::with_capacity(4 + header.len() + points.len());
        raw.extend_from_slice(&(header.len() as u32).to_le_bytes());
        raw.extend_from_slice(&header);
        raw.extend_from_slice(&points);
        Cow::Owned(raw)
    } else {
        return Ok(None);
    };
    Ok(Some(RawSample {
        service,
        wire_type,
        bytes,
        log_time: message.log_time,
        sequence: message.sequence,
    }))
}

/// A recorded sample of `service` as JSON, as `echo --json` prints it (a cloud as a whole
/// `foxglove.PointCloud`); `None` for bytes that are no sample of it.
pub fn view_of(service: &str, bytes: &[u8]) -> Option<Value> {
    with_topic!(service, |topic| decode_fixed(topic, bytes).map(|v| v.json()), |topic| {
        let (header, elements) = split_slice(bytes)?;
        decode_slice(topic, header, elements).map(|(h, e)| h.record_json(&e))
    })
    .ok()
    .flatten()
}

fn decode_fixed<T: Wire>(_topic: &sandcell_ipc::services::Topic<T>, bytes: &[u8]) -> Option<T> {
    T::from_bytes(bytes)
}

fn decode_slice<H: Wire, P: Wire>(
    _topic: &sandcell_ipc::services::SliceTopic<H, P>,
    header: &[u8],
    elements: &[u8],
) -> Option<(H, Vec<P>)> {
    Some((H::from_bytes(header)?, slice_from_bytes(elements)?))
}

/// A recording read from its bytes, as far as it is readable.
#[derive(Debug)]
pub struct Recovered<'a> {
    /// Every message up to the first damaged or missing record.
    pub messages: Vec<mcap::Message<'a>>,
    /// Why reading stopped early: `None` for a complete file.
    pub cut: Option<String>,
    /// The file's `sandcell` metadata.
    pub metadata: BTreeMap<String, String>,
}

/// Reads `bytes` (a recording named `file`) up to its last complete chunk. A file with no
/// readable message is an error that names it.
pub fn read<'a>(file: &Path, bytes: &'a [u8]) -> anyhow::Result<Recovered<'a>> {
    let bad = |e: &dyn std::fmt::Display| {
        anyhow::anyhow!("{} is not a readable MCAP recording: {e}", file.display())
    };
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let mut messages = Vec::new();
    let mut cut = None;
    let stream = mcap::MessageStream::new_with_options(bytes, options).map_err(|e| bad(&e))?;
    for message in stream {
        match message {
            Ok(message) => messages.push(message),
            Err(error) => {
                cut = Some(error.to_string());
                break;
            }
        }
    }
    if cut.is_none() && !bytes.ends_with(mcap::MAGIC) {
        cut = Some("the file ends without the closing magic".to_owned());
    }
    if messages.is_empty()
        && let Some(why) = &cut
    {
        return Err(bad(why));
    }
    let mut metadata = BTreeMap::new();
    for record in mcap::read::LinearReader::new_with_options(bytes, options).map_err(|e| bad(&e))? {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "sandcell" => metadata = m.metadata,
            Ok(mcap::records::Record::Chunk { .. } | mcap::records::Record::Metadata(_)) => {}
            Ok(mcap::records::Record::DataEnd(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    Ok(Recovered { messages, cut, metadata })
}

/// Says on stderr how much of a cut recording was read.
pub fn say_recovered(file: &Path, recovered: &Recovered<'_>) {
    if let Some(why) = &recovered.cut {
        let span = match (recovered.messages.first(), recovered.messages.last()) {
            (Some(a), Some(b)) => (b.log_time.saturating_sub(a.log_time)) as f64 * 1e-9,
            _ => 0.0,
        };
        #[allow(clippy::print_stderr)]
        {
            eprintln!(
                "{}: cut short ({why}); recovered {} messages, {span:.1} s, up to its last \
                 complete chunk",
                file.display(),
                recovered.messages.len()
            );
        }
    }
}

/// The batches of a drain written to `file` until `done` says stop; what each service got.
pub fn write_until(
    drain: &mut Drain,
    file: &mut RecordingFile,
    mut done: impl FnMut(u64) -> bool,
) -> anyhow::Result<BTreeMap<&'static str, Taken>> {
    let mut total = 0u64;
    while !done(total) {
        if let Some(batch) = drain.next(Duration::from_millis(20)) {
            for entry in &batch {
                file.write(entry)?;
                total += 1;
            }
        }
    }
    let taken = drain.stop()?;
    for batch in drain.remaining() {
        for entry in &batch {
            file.write(entry)?;
        }
    }
    Ok(taken)
}

/// A JSON channel for `service` (messages as `echo --json` prints them), for writers of JSON
/// only (a recording over Zenoh).
pub(crate) fn json_channel<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    service: &str,
    wire_type: &str,
    metadata: &BTreeMap<String, String>,
) -> anyhow::Result<u16> {
    let name = wire_type.replace('/', ".");
    let schema = json!({ "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name, "type": "object" });
    let id = writer.add_schema(&name, "jsonschema", schema.to_string().as_bytes())?;
    Ok(writer.add_channel(id, service, "json", metadata)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sandcell_ipc::msg::{JointState, Stamp};
    use sandcell_ipc::services::{JOINT_STATE, SCANNER_CLOUD};

    /// A test's folder, removed when the test ends, also when it fails.
    struct Folder(PathBuf);

    impl Drop for Folder {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn folder(tag: &str) -> Folder {
        let dir =
            std::env::temp_dir().join(format!("sandcell-cellscope-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Folder(dir)
    }

    fn joint_state(seq: u64) -> Entry {
        let state = JointState {
            stamp: Stamp { seq, cell_time_ns: seq * 1_000_000, publish_mono_ns: 7 * seq },
            tick: seq,
            q: [0.1 * seq as f64, -0.2, 0.3, 1e-9 * seq as f64],
            ..JointState::default()
        };
        Entry {
            service: JOINT_STATE.name,
            kind: Kind::Fixed,
            thinned: true,
            wire_type: JointState::wire_name(),
            element_type: None,
            seq,
            publish_mono_ns: state.stamp.publish_mono_ns,
            received_mono_ns: mono_now_ns(),
            raw: state.as_bytes().to_vec(),
            view: seq.is_multiple_of(20).then(|| state.json()),
        }
    }

    fn cloud(seq: u64, points: usize) -> Entry {
        let header = CloudHeader {
            stamp: Stamp { seq, cell_time_ns: 5, publish_mono_ns: 6 },
            cloud_id: 42,
            face_id: 3,
            ..CloudHeader::default()
        };
        let points: Vec<Point> = (0..points)
            .map(|i| Point { x: i as f32 * 1e-3, y: -(i as f32), z: 0.25, intensity: 0.5 })
            .collect();
        let mut raw = (header.as_bytes().len() as u32).to_le_bytes().to_vec();
        raw.extend_from_slice(header.as_bytes());
        raw.extend_from_slice(slice_bytes(&points));
        Entry {
            service: SCANNER_CLOUD.name,
            kind: Kind::Cloud,
            thinned: false,
            wire_type: CloudHeader::wire_name(),
            element_type: Some(Point::wire_name()),
            seq,
            publish_mono_ns: 6,
            received_mono_ns: mono_now_ns(),
            raw,
            view: None,
        }
    }

    #[test]
    fn every_sample_comes_back_byte_for_byte_in_every_compression() {
        let folder = folder("roundtrip");
        let dir = &folder.0;
        for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
            let path = dir.join(format!("{}.mcap", compression.name()));
            let mut file = RecordingFile::create(&path, compression, &BTreeMap::new()).unwrap();
            let entries: Vec<Entry> =
                (1..=200).map(joint_state).chain([cloud(1, 1000), cloud(2, 0)]).collect();
            for entry in &entries {
                file.write(entry).unwrap();
            }
            file.finish().unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let recovered = read(&path, &bytes).unwrap();
            assert!(recovered.cut.is_none(), "{:?}", recovered.cut);
            let samples: Vec<RawSample<'_>> =
                recovered.messages.iter().filter_map(|m| raw_sample(m).unwrap()).collect();
            assert_eq!(samples.len(), entries.len());
            for (sample, entry) in samples.iter().zip(&entries) {
                assert_eq!((sample.service, &sample.bytes[..]), (entry.service, &entry.raw[..]));
            }
            // The JSON views: every 20th joint state, both clouds as foxglove.PointCloud.
            let views: Vec<&mcap::Message<'_>> = recovered
                .messages
                .iter()
                .filter(|m| m.channel.message_encoding == "json")
                .collect();
            assert_eq!(views.len(), 10 + 2);
            let cloud: Value = serde_json::from_slice(&views.last().unwrap().data).unwrap();
            assert_eq!(cloud["point_stride"], 16);
            assert_eq!(view_of(SCANNER_CLOUD.name, &entries[200].raw).unwrap()["point_stride"], 16);
        }
        let sizes: Vec<u64> = ["zstd", "lz4", "none"]
            .iter()
            .map(|c| std::fs::metadata(dir.join(format!("{c}.mcap"))).unwrap().len())
            .collect();
        assert!(sizes[0] < sizes[2] && sizes[1] < sizes[2], "compressed smaller: {sizes:?}");
    }

    #[test]
    fn a_file_cut_short_is_read_up_to_its_last_complete_chunk() {
        let folder = folder("cut");
        let dir = &folder.0;
        let path = dir.join("cut.mcap");
        let mut file = RecordingFile::create(&path, Compression::Zstd, &BTreeMap::new()).unwrap();
        // About 13 MiB of joint states: three whole chunks of 4 MiB and a part of one.
        for seq in 1..=100_000 {
            file.write(&joint_state(seq)).unwrap();
        }
        file.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let whole = read(&path, &bytes).unwrap().messages.len();
        let cut = &bytes[..bytes.len() * 2 / 3];
        let recovered = read(&path, cut).unwrap();
        assert!(recovered.cut.is_some());
        let samples: Vec<u32> = recovered
            .messages
            .iter()
            .filter_map(|m| raw_sample(m).unwrap())
            .map(|s| s.sequence)
            .collect();
        assert!(samples.len() > 40_000 && recovered.messages.len() < whole, "{}", samples.len());
        assert!(samples.iter().enumerate().all(|(i, &seq)| seq as usize == i + 1));
        let error = read(&path, &bytes[..100]).unwrap_err().to_string();
        assert!(error.contains("cut.mcap") && error.contains("not a readable MCAP"), "{error}");
    }
}
