//! A fake Net F/T on a UDP socket, for tests and for commissioning without a sensor: it answers
//! RDT requests like the real box and streams records at 1 kHz, serves its configuration over
//! HTTP (`netftapi2.xml`) like the box's web server, and can be told to drop records, send
//! short or garbage datagrams, set status bits, fall silent or reboot.
//!
//! Its readings are a known function of the record's `ft_sequence` ([`FakeNetFt::counts`]), so a
//! test can check every published sample's scaling exactly.

use core::time::Duration;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use crate::calibration::Calibration;
use crate::rdt::{Command, Record, Request};
use crate::web::WebPage;

/// What the fake has done, for a test to compare with the driver's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FakeStats {
    /// Records sent.
    pub sent: u64,
    /// Records numbered but not sent (dropped on request).
    pub dropped: u64,
    /// Short and garbage datagrams sent.
    pub junk: u64,
    /// Start requests received.
    pub starts: u64,
    /// Stop requests received.
    pub stops: u64,
    /// Requests that were not valid RDT requests.
    pub bad_requests: u64,
    /// The `rdt_sequence` of the newest record numbered.
    pub rdt_sequence: u32,
    /// The `ft_sequence` of the newest record numbered.
    pub ft_sequence: u32,
    /// True while streaming to a client.
    pub streaming: bool,
}

#[derive(Debug, Default)]
struct Control {
    stats: FakeStats,
    client: Option<SocketAddr>,
    remaining: Option<u32>,
    drop_next: u32,
    short_next: u32,
    garbage_next: u32,
    status: u32,
    silent_until: Option<Instant>,
    forget_client: bool,
}

/// A running fake device; stops when dropped.
#[derive(Debug)]
pub struct FakeNetFt {
    addr: SocketAddr,
    web: WebPage,
    control: Arc<Mutex<Control>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeNetFt {
    /// Binds `bind` (port 0: any free port) and serves until dropped, streaming at `rate_hz`;
    /// its web server listens on any free TCP port of the same address
    /// ([`FakeNetFt::http_addr`]) and serves the default calibration (1,000,000 counts per N
    /// and per N·m).
    pub fn start(bind: SocketAddr, rate_hz: u32) -> std::io::Result<Self> {
        let http = SocketAddr::new(bind.ip(), 0);
        Self::start_with(bind, http, rate_hz, fake_calibration())
    }

    /// As [`FakeNetFt::start`], its web server on `http` serving `calibration`.
    pub fn start_with(
        bind: SocketAddr,
        http: SocketAddr,
        rate_hz: u32,
        calibration: Calibration,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        let addr = socket.local_addr()?;
        let web = WebPage::start(http, calibration)?;
        let control = Arc::new(Mutex::new(Control::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let period = Duration::from_secs_f64(1.0 / f64::from(rate_hz.max(1)));
        let thread = {
            let control = control.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("fake-netft".into())
                .spawn(move || serve(&socket, &control, &stop, period))?
        };
        Ok(Self { addr, web, control, stop, thread: Some(thread) })
    }

    /// The address the fake listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address of its web server.
    pub fn http_addr(&self) -> SocketAddr {
        self.web.addr()
    }

    /// The configuration its web server serves from now on; `None`: it answers 404, as a box
    /// whose web server is off.
    pub fn set_calibration(&self, calibration: Option<Calibration>) {
        self.web.set(calibration);
    }

    /// Pages its web server has served.
    pub fn pages_served(&self) -> u64 {
        self.web.served()
    }

    /// The counts the fake reports for a sample: every axis differs, both signs occur.
    pub fn counts(ft_sequence: u32) -> [i32; 6] {
        let s = i64::from(ft_sequence);
        core::array::from_fn(|axis| {
            let a = axis as i64 + 1;
            (((s * 7919 * a) % 2_000_001) - 1_000_000) as i32 * if axis % 2 == 0 { 1 } else { -1 }
        })
    }

    /// What it has done so far.
    pub fn stats(&self) -> FakeStats {
        self.lock().stats
    }

    /// Numbers the next `n` records but does not send them (lost packets).
    pub fn drop_next(&self, n: u32) {
        self.lock().drop_next += n;
    }

    /// Sends `n` datagrams shorter than a record before the next records.
    pub fn send_short(&self, n: u32) {
        self.lock().short_next += n;
    }

    /// Sends `n` datagrams of garbage (longer than a record) before the next records.
    pub fn send_garbage(&self, n: u32) {
        self.lock().garbage_next += n;
    }

    /// Sets the status word of the records from now on (0: healthy).
    pub fn set_status(&self, status: u32) {
        self.lock().status = status;
    }

    /// Sends nothing for `duration` (a cable pulled), then streams on by itself.
    pub fn go_silent(&self, duration: Duration) {
        self.lock().silent_until = Some(Instant::now() + duration);
    }

    /// Sends nothing for `duration` and forgets its client (a reboot): it streams again only
    /// after a new start request.
    pub fn reboot(&self, duration: Duration) {
        let mut control = self.lock();
        control.silent_until = Some(Instant::now() + duration);
        control.forget_client = true;
    }

    fn lock(&self) -> MutexGuard<'_, Control> {
        self.control.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Drop for FakeNetFt {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn serve(socket: &UdpSocket, control: &Mutex<Control>, stop: &AtomicBool, period: Duration) {
    let lock = || control.lock().unwrap_or_else(PoisonError::into_inner);
    let mut next = Instant::now() + period;
    let mut buf = [0u8; 64];
    if socket.set_nonblocking(true).is_err() {
        return;
    }
    while !stop.load(Ordering::Relaxed) {
        // Requests, then sleep to the next record's time (a socket timeout would be rounded up
        // to the kernel's tick; `sleep` is precise to tens of microseconds).
        while let Ok((len, from)) = socket.recv_from(&mut buf) {
            request(&mut lock(), &buf[..len], from);
        }
        let now = Instant::now();
        if now < next {
            std::thread::sleep(next - now);
        }
        while let Ok((len, from)) = socket.recv_from(&mut buf) {
            request(&mut lock(), &buf[..len], from);
        }
        next += period;
        let now = Instant::now();
        if now > next + period * 10 {
            // Far behind (the machine stalled): go on from now rather than burst.
            next = now + period;
        }

        let mut c = lock();
        if let Some(until) = c.silent_until {
            if now < until {
                if c.forget_client {
                    c.client = None;
                    c.stats.streaming = false;
                }
                continue;
            }
            c.silent_until = None;
            c.forget_client = false;
        }
        let Some(client) = c.client else { continue };
        for _ in 0..std::mem::take(&mut c.short_next) {
            c.stats.junk += 1;
            let _ = socket.send_to(&[0x12, 0x34, 0x00], client);
        }
        for i in 0..std::mem::take(&mut c.garbage_next) {
            c.stats.junk += 1;
            let garbage: Vec<u8> = (0..40 + i as usize % 8).map(|k| (k * 37 + 11) as u8).collect();
            let _ = socket.send_to(&garbage, client);
        }
        c.stats.rdt_sequence = c.stats.rdt_sequence.wrapping_add(1);
        c.stats.ft_sequence = c.stats.ft_sequence.wrapping_add(1);
        let record = Record {
            rdt_sequence: c.stats.rdt_sequence,
            ft_sequence: c.stats.ft_sequence,
            status: c.status,
            counts: FakeNetFt::counts(c.stats.ft_sequence),
        };
        if c.drop_next > 0 {
            c.drop_next -= 1;
            c.stats.dropped += 1;
        } else if socket.send_to(&record.encode(), client).is_ok() {
            c.stats.sent += 1;
        }
        if let Some(left) = c.remaining.as_mut() {
            *left -= 1;
            if *left == 0 {
                c.client = None;
                c.stats.streaming = false;
            }
        }
    }
}

/// The calibration the fake serves unless told otherwise.
pub fn fake_calibration() -> Calibration {
    Calibration {
        serial: "FT-FAKE-0001".into(),
        name: "sandcell fake".into(),
        rated: Some([660.0, 660.0, 1980.0, 60.0, 60.0, 60.0]),
        rdt_rate_hz: Some(1000),
        ..Calibration::default()
    }
}

fn request(c: &mut Control, bytes: &[u8], from: SocketAddr) {
    match Request::decode(bytes) {
        Ok(Request { command: Command::StartRealtime, sample_count }) => {
            c.stats.starts += 1;
            c.stats.rdt_sequence = 0;
            c.client = Some(from);
            c.remaining = (sample_count > 0).then_some(sample_count);
            c.stats.streaming = true;
        }
        Ok(Request { command: Command::Stop, .. }) => {
            c.stats.stops += 1;
            c.client = None;
            c.stats.streaming = false;
        }
        Ok(Request { command: Command::SetSoftwareBias, .. }) => {}
        Err(_) => c.stats.bad_requests += 1,
    }
}
