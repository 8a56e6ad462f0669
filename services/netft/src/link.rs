//! The driver's core without sockets or IPC: records in, wrench samples and link changes out,
//! with time passed in, so every rule (scaling, the tool transform, bias, losses, silence) is
//! tested without a network.

use nalgebra::{Rotation3, Vector3};
use sandcell_ipc::msg::{MessageText, SensorStatus, WrenchSample, sensor_flags};

use crate::calibration::Scale;
use crate::config::NetFtConfig;
use crate::rdt::{NotARecord, Record};

/// What became of one datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// A record, converted: publish it.
    Sample(WrenchSample),
    /// Not a record (wrong length): counted and dropped.
    Rejected(NotARecord),
    /// A record whose sequence is not after the newest one (late or repeated): counted and
    /// dropped, so no older reading follows a newer one.
    OutOfOrder {
        /// Its sequence.
        rdt_sequence: u32,
        /// The newest sequence taken.
        newest: u32,
    },
}

/// A change of the link's health, to report at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// The first record arrived: the sensor streams.
    Streaming,
    /// No record for the silence limit.
    Silent {
        /// Time since the last record when it was noticed, ns.
        since_last_ns: u64,
    },
    /// Records arrive again after a silence.
    Back {
        /// How long the sensor was silent, ns.
        silent_ns: u64,
    },
    /// The status word reports a fault (or a different one).
    StatusFault(u32),
    /// The status word is healthy again.
    StatusHealthy,
}

/// The link to one Net F/T.
#[derive(Debug)]
pub struct Link {
    counts_per_force: f64,
    counts_per_torque: f64,
    rotation: Rotation3<f64>,
    origin: Vector3<f64>,
    silence_ns: u64,
    restart_interval_ns: u64,
    bias_samples: u32,
    force_range: f64,
    torque_range: f64,
    status: SensorStatus,
    newest: Option<u32>,
    restarted: bool,
    streaming: bool,
    last_record_ns: Option<u64>,
    silent_since_ns: Option<u64>,
    last_start_ns: Option<u64>,
    bias: [f64; 6],
    biased: bool,
    collecting: Option<(u32, [f64; 6])>,
}

impl Link {
    /// A link with the driver's configuration and the counts `scale` resolved for it.
    pub fn new(config: &NetFtConfig, scale: &Scale) -> Self {
        Self {
            counts_per_force: scale.counts_per_newton,
            counts_per_torque: scale.counts_per_newton_metre,
            rotation: config.tool.rotation(),
            origin: config.tool.origin(),
            silence_ns: (config.silence_ms * 1e6) as u64,
            restart_interval_ns: config.restart_interval_ms * 1_000_000,
            bias_samples: config.bias_samples,
            force_range: scale.force_range_n,
            torque_range: scale.torque_range_nm,
            status: SensorStatus::default(),
            newest: None,
            restarted: false,
            streaming: false,
            last_record_ns: None,
            silent_since_ns: None,
            last_start_ns: None,
            bias: [0.0; 6],
            biased: false,
            collecting: None,
        }
    }

    /// A start request was sent at `now_ns`. The sensor numbers a new stream from 1; records of
    /// the old one may still arrive first, so the first record numbered at or below the newest one
    /// starts the new stream (no loss, not out of order).
    pub fn start_sent(&mut self, now_ns: u64) {
        self.status.start_requests += 1;
        self.last_start_ns = Some(now_ns);
        self.restarted = self.newest.is_some();
    }

    /// True when a start request is due: none sent yet; or no record for a restart interval
    /// (never, or silent that long) and none asked for within the interval. A stall of a few
    /// milliseconds is a silence but no reason to restart the stream.
    pub fn start_due(&self, now_ns: u64) -> bool {
        let Some(sent) = self.last_start_ns else { return true };
        let waiting_since = match (self.streaming, self.silent_since_ns) {
            (false, _) => sent,
            (true, Some(since)) => since.max(sent),
            (true, None) => return false,
        };
        now_ns.saturating_sub(waiting_since) >= self.restart_interval_ns
    }

    /// Takes one datagram received at `now_ns`.
    pub fn datagram(&mut self, bytes: &[u8], now_ns: u64) -> (Outcome, Vec<Change>) {
        let record = match Record::decode(bytes) {
            Ok(record) => record,
            Err(error) => {
                self.status.rejected += 1;
                return (Outcome::Rejected(error), Vec::new());
            }
        };
        if let Some(newest) = self.newest {
            let step = record.rdt_sequence.wrapping_sub(newest);
            if self.restarted && record.rdt_sequence <= newest {
                // The new stream's first record: the baseline from now on.
                self.restarted = false;
            } else if step == 0 || step > u32::MAX / 2 {
                self.status.out_of_order += 1;
                return (
                    Outcome::OutOfOrder { rdt_sequence: record.rdt_sequence, newest },
                    Vec::new(),
                );
            } else {
                self.status.lost += u64::from(step - 1);
            }
        }
        self.newest = Some(record.rdt_sequence);
        self.status.received += 1;
        self.last_record_ns = Some(now_ns);

        let mut changes = Vec::new();
        if !self.streaming {
            self.streaming = true;
            changes.push(Change::Streaming);
        }
        if let Some(since) = self.silent_since_ns.take() {
            self.status.silent = 0;
            changes.push(Change::Back { silent_ns: now_ns.saturating_sub(since) });
        }
        if record.status != 0 {
            self.status.faulted += 1;
        }
        if record.status != self.status.last_status {
            changes.push(if record.status == 0 {
                Change::StatusHealthy
            } else {
                Change::StatusFault(record.status)
            });
        }
        self.status.last_status = record.status;
        (Outcome::Sample(self.sample(&record)), changes)
    }

    /// Checks for silence at `now_ns`.
    pub fn poll(&mut self, now_ns: u64) -> Option<Change> {
        let last = self.last_record_ns?;
        let since_last_ns = now_ns.saturating_sub(last);
        if self.silent_since_ns.is_none() && since_last_ns >= self.silence_ns {
            self.silent_since_ns = Some(last);
            self.status.silences += 1;
            self.status.silent = 1;
            return Some(Change::Silent { since_last_ns });
        }
        None
    }

    /// When the link must be polled next for silence to be noticed in time (`None`: no record
    /// yet, or already silent).
    pub fn silence_deadline(&self) -> Option<u64> {
        match (self.last_record_ns, self.silent_since_ns) {
            (Some(last), None) => Some(last + self.silence_ns),
            _ => None,
        }
    }

    /// Starts a bias: the mean of the next `bias-samples` records becomes the bias.
    pub fn begin_bias(&mut self) {
        if self.collecting.is_none() {
            self.collecting = Some((0, [0.0; 6]));
        }
    }

    /// True while a bias is being collected.
    pub fn biasing(&self) -> bool {
        self.collecting.is_some()
    }

    /// Records collected of the current bias, and how many it takes.
    pub fn bias_progress(&self) -> (u32, u32) {
        (self.collecting.map_or(0, |(n, _)| n), self.bias_samples)
    }

    /// Gives up a bias in progress.
    pub fn cancel_bias(&mut self) {
        self.collecting = None;
    }

    /// True once the first record arrived.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// The counters and state, for `sensor/status` (stamp and fault text left to the caller).
    pub fn status(&self) -> SensorStatus {
        self.status
    }

    /// What is wrong with the link in words, `None` when healthy. `address` names the sensor.
    pub fn fault(&self, address: &str, now_ns: u64) -> Option<String> {
        let mut parts = Vec::new();
        if let Some(since) = self.silent_since_ns {
            parts.push(format!(
                "no record from the Net F/T at {address} for {:.1} ms (limit {:.1} ms); asking it \
                 to stream again every {} ms",
                now_ns.saturating_sub(since) as f64 * 1e-6,
                self.silence_ns as f64 * 1e-6,
                self.restart_interval_ns / 1_000_000
            ));
        }
        if self.status.last_status != 0 {
            parts.push(format!(
                "the Net F/T reports status {:#010x} (see the status code table of its manual; \
                 its web page shows the cause)",
                self.status.last_status
            ));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }

    /// The status record with its fault text.
    pub fn status_record(&self, address: &str, now_ns: u64) -> SensorStatus {
        let mut status = self.status;
        status.fault = MessageText::new(self.fault(address, now_ns).as_deref().unwrap_or(""));
        status
    }

    /// The wrench of a record in the tool frame, biased, with its flags.
    fn sample(&mut self, record: &Record) -> WrenchSample {
        let c = record.counts.map(f64::from);
        let force_s = Vector3::new(c[0], c[1], c[2]) / self.counts_per_force;
        let torque_s = Vector3::new(c[3], c[4], c[5]) / self.counts_per_torque;
        let force = self.rotation * force_s;
        let torque = self.rotation * torque_s + self.origin.cross(&force);
        let raw = [force.x, force.y, force.z, torque.x, torque.y, torque.z];

        if let Some((n, mut sum)) = self.collecting {
            for (s, r) in sum.iter_mut().zip(raw) {
                *s += r;
            }
            let n = n + 1;
            if n >= self.bias_samples {
                self.bias = sum.map(|s| s / f64::from(n));
                self.biased = true;
                self.collecting = None;
            } else {
                self.collecting = Some((n, sum));
            }
        }

        let mut flags = 0;
        if record.status != 0 {
            flags |= sensor_flags::FAULT;
        }
        if !self.biased {
            flags |= sensor_flags::UNBIASED;
        }
        let saturated = |values: &Vector3<f64>, range: f64| {
            range > 0.0 && values.iter().any(|v| v.abs() >= range)
        };
        if saturated(&force_s, self.force_range) || saturated(&torque_s, self.torque_range) {
            flags |= sensor_flags::SATURATED;
        }
        WrenchSample {
            sensor_sequence: u64::from(record.ft_sequence),
            force: [raw[0] - self.bias[0], raw[1] - self.bias[1], raw[2] - self.bias[2]],
            torque: [raw[3] - self.bias[3], raw[4] - self.bias[4], raw[5] - self.bias[5]],
            sensor_status: record.status,
            sensor_flags: flags,
            ..WrenchSample::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ToolTransform;

    const MS: u64 = 1_000_000;

    fn record(seq: u32, counts: [i32; 6]) -> Vec<u8> {
        Record { rdt_sequence: seq, ft_sequence: seq.wrapping_add(100), status: 0, counts }
            .encode()
            .to_vec()
    }

    fn sample(outcome: Outcome) -> WrenchSample {
        match outcome {
            Outcome::Sample(sample) => sample,
            other => panic!("not a sample: {other:?}"),
        }
    }

    #[test]
    fn counts_are_scaled_and_carried_into_the_tool_frame() {
        let config = NetFtConfig {
            counts_per_force: Some(1_000.0),
            counts_per_torque: Some(100_000.0),
            tool: ToolTransform {
                rotation_rpy_deg: [0.0, 0.0, 90.0],
                sensor_origin_m: [0.0, 0.0, -0.1],
            },
            ..NetFtConfig::default()
        };
        let mut link = Link::new(&config, &Scale::given(&config));
        let (outcome, changes) = link.datagram(&record(1, [2_000, 0, -5_000, 0, 0, 100_000]), 0);
        assert_eq!(changes, vec![Change::Streaming]);
        let s = sample(outcome);
        // S's x (2 N) is T's y; S's z (−5 N) stays; τ = R τ_S + r × F with r = (0, 0, −0.1).
        let expected_force = [0.0, 2.0, -5.0];
        let expected_torque = [0.1 * 2.0, 0.0, 1.0];
        for k in 0..3 {
            assert!((s.force[k] - expected_force[k]).abs() < 1e-12, "{:?}", s.force);
            assert!((s.torque[k] - expected_torque[k]).abs() < 1e-12, "{:?}", s.torque);
        }
        assert_eq!(s.sensor_sequence, 101);
        assert_eq!(s.sensor_flags, sensor_flags::UNBIASED);
    }

    #[test]
    fn losses_are_counted_from_sequence_gaps_and_stale_records_dropped() {
        let mut link = Link::new(&NetFtConfig::default(), &Scale::given(&NetFtConfig::default()));
        link.start_sent(0);
        for seq in [1, 2, 5, 6, 6, 3, 10] {
            link.datagram(&record(seq, [0; 6]), 0);
        }
        let status = link.status();
        assert_eq!((status.received, status.lost, status.out_of_order), (5, 2 + 3, 2));
        // A new stream starts again at 1 and is no loss, even after late records of the old one.
        link.start_sent(0);
        assert!(matches!(link.datagram(&record(11, [0; 6]), 0).0, Outcome::Sample(_)));
        assert!(matches!(link.datagram(&record(1, [0; 6]), 0).0, Outcome::Sample(_)));
        assert!(matches!(link.datagram(&record(2, [0; 6]), 0).0, Outcome::Sample(_)));
        assert!(matches!(link.datagram(&record(2, [0; 6]), 0).0, Outcome::OutOfOrder { .. }));
        assert_eq!(link.status().lost, 5);
        assert_eq!(link.status().out_of_order, 3);
        // Wrap-around of the 32-bit sequence.
        let mut link = Link::new(&NetFtConfig::default(), &Scale::given(&NetFtConfig::default()));
        link.datagram(&record(u32::MAX, [0; 6]), 0);
        link.datagram(&record(1, [0; 6]), 0);
        assert_eq!(link.status().lost, 1);
    }

    #[test]
    fn short_and_long_datagrams_are_rejected_and_counted() {
        let mut link = Link::new(&NetFtConfig::default(), &Scale::given(&NetFtConfig::default()));
        assert_eq!(link.datagram(&[1, 2, 3], 0).0, Outcome::Rejected(NotARecord { len: 3 }));
        assert!(matches!(link.datagram(&[0; 64], 0).0, Outcome::Rejected(_)));
        assert_eq!(link.status().rejected, 2);
        assert!(!link.streaming());
    }

    #[test]
    fn silence_is_noticed_at_the_limit_and_the_return_reported() {
        let mut link = Link::new(&NetFtConfig::default(), &Scale::given(&NetFtConfig::default()));
        assert_eq!(link.poll(10 * MS), None, "no record yet: waiting, not silent");
        link.datagram(&record(1, [0; 6]), 10 * MS);
        assert_eq!(link.silence_deadline(), Some(13 * MS));
        assert_eq!(link.poll(13 * MS - 1), None);
        assert_eq!(link.poll(13 * MS), Some(Change::Silent { since_last_ns: 3 * MS }));
        assert_eq!(link.poll(20 * MS), None, "reported once");
        assert!(link.fault("127.0.0.1:49152", 20 * MS).unwrap().contains("10.0 ms"));
        assert!(link.start_due(20 * MS), "no request sent yet");
        link.start_sent(0);
        // Silent since the record at 10 ms: a restart 100 ms later, then every 100 ms.
        assert!(!link.start_due(109 * MS));
        assert!(link.start_due(110 * MS));
        link.start_sent(110 * MS);
        assert!(!link.start_due(209 * MS));
        assert!(link.start_due(210 * MS));
        let (_, changes) = link.datagram(&record(1, [0; 6]), 250 * MS);
        assert_eq!(changes, vec![Change::Back { silent_ns: 240 * MS }]);
        assert_eq!(link.fault("x", 250 * MS), None);
        let status = link.status();
        assert_eq!((status.silences, status.silent, status.lost), (1, 0, 0));
    }

    #[test]
    fn status_faults_flag_samples_and_change_once() {
        let mut link = Link::new(&NetFtConfig::default(), &Scale::given(&NetFtConfig::default()));
        let faulty = Record { rdt_sequence: 1, status: 0x8000_0001, ..Record::default() };
        let (outcome, changes) = link.datagram(&faulty.encode(), 0);
        assert_eq!(changes, vec![Change::Streaming, Change::StatusFault(0x8000_0001)]);
        let s = sample(outcome);
        assert_eq!(s.sensor_status, 0x8000_0001);
        assert_ne!(s.sensor_flags & sensor_flags::FAULT, 0);
        let again = Record { rdt_sequence: 2, ..faulty };
        assert_eq!(link.datagram(&again.encode(), 0).1, vec![]);
        assert!(link.fault("x", 0).unwrap().contains("0x80000001"));
        assert_eq!(link.datagram(&record(3, [0; 6]), 0).1, vec![Change::StatusHealthy]);
        assert_eq!(link.status().faulted, 2);
    }

    #[test]
    fn a_bias_is_the_mean_of_the_next_records() {
        let config =
            NetFtConfig { bias_samples: 4, counts_per_force: Some(1.0), ..NetFtConfig::default() };
        let mut link = Link::new(&config, &Scale::given(&config));
        link.begin_bias();
        for (seq, fx) in [(1, 1), (2, 2), (3, 3), (4, 6)] {
            let s = sample(link.datagram(&record(seq, [fx, 0, 0, 0, 0, 0]), 0).0);
            assert_eq!(s.sensor_flags & sensor_flags::UNBIASED != 0, seq < 4, "seq {seq}");
        }
        assert!(!link.biasing());
        let s = sample(link.datagram(&record(5, [10, 0, 0, 0, 0, 0]), 0).0);
        assert!((s.force[0] - 7.0).abs() < 1e-12);
        assert_eq!(s.sensor_flags, 0);
    }

    #[test]
    fn saturation_is_flagged_against_the_range() {
        let config = NetFtConfig {
            counts_per_force: Some(1.0),
            force_range_n: 100.0,
            ..NetFtConfig::default()
        };
        let mut link = Link::new(&config, &Scale::given(&config));
        let s = sample(link.datagram(&record(1, [0, -100, 0, 0, 0, 0]), 0).0);
        assert_ne!(s.sensor_flags & sensor_flags::SATURATED, 0);
    }
}
