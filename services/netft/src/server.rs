//! The box's side of RDT for a program that has readings of its own to stream (the simulator
//! serving its sensor as a Net F/T): start and stop requests taken from the socket as a box
//! takes them, one record per reading offered sent to the client that asked (all of them, or
//! the count it asked for), the readings in counts of the box's calibration, and its
//! configuration page on its web server.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use crate::calibration::Calibration;
use crate::rdt::{Command, Record, Request};
use crate::web::WebPage;

/// A Net F/T box streaming what it is offered.
#[derive(Debug)]
pub struct RdtServer {
    socket: UdpSocket,
    web: WebPage,
    counts_per_newton: f64,
    counts_per_newton_metre: f64,
    client: Option<SocketAddr>,
    remaining: Option<u32>,
    rdt_sequence: u32,
    ft_sequence: u32,
    sent: u64,
    /// Until when the link is cut: nothing sent, every request lost.
    silent_until: Option<Instant>,
}

impl RdtServer {
    /// Binds RDT on `bind` (UDP) and the web server on `http` (TCP; port 0: any free port),
    /// with `calibration`.
    pub fn bind(
        bind: SocketAddr,
        http: SocketAddr,
        calibration: Calibration,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        socket.set_nonblocking(true)?;
        let (counts_per_newton, counts_per_newton_metre) =
            (calibration.counts_per_newton(), calibration.counts_per_newton_metre());
        let web = WebPage::start(http, calibration)?;
        Ok(Self {
            socket,
            web,
            counts_per_newton,
            counts_per_newton_metre,
            client: None,
            remaining: None,
            rdt_sequence: 0,
            ft_sequence: 0,
            sent: 0,
            silent_until: None,
        })
    }

    /// The RDT address.
    pub fn addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The web server's address.
    pub fn http_addr(&self) -> SocketAddr {
        self.web.addr()
    }

    /// Records sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Cuts the link for `duration`, as a pulled cable would: no record reaches the client
    /// and no request the box. The box keeps streaming to its client, which gets the records
    /// again once the time is up.
    pub fn silence(&mut self, duration: Duration) {
        self.silent_until = Some(Instant::now() + duration);
        tracing::info!(ms = duration.as_millis() as u64, "Net F/T link cut: the box falls silent");
    }

    /// Takes the requests that arrived, then numbers one reading (forces N, torques N·m, in
    /// the sensor's frame, unbiased) and sends it to the client streaming, if one is.
    pub fn offer(&mut self, reading: [f64; 6], status: u32) {
        let mut buf = [0u8; 64];
        let silent = self.silent_until.is_some_and(|until| Instant::now() < until);
        if !silent {
            self.silent_until = None;
        }
        while let Ok((len, from)) = self.socket.recv_from(&mut buf) {
            if silent {
                continue;
            }
            match Request::decode(&buf[..len]) {
                Ok(Request { command: Command::StartRealtime, sample_count }) => {
                    self.client = Some(from);
                    self.remaining = (sample_count > 0).then_some(sample_count);
                    self.rdt_sequence = 0;
                }
                Ok(Request { command: Command::Stop, .. }) => self.client = None,
                // The box's own bias is not used: the driver biases.
                Ok(Request { command: Command::SetSoftwareBias, .. }) => {}
                Err(error) => tracing::debug!(%error, %from, "not an RDT request"),
            }
        }
        self.ft_sequence = self.ft_sequence.wrapping_add(1);
        let Some(client) = self.client else { return };
        self.rdt_sequence = self.rdt_sequence.wrapping_add(1);
        if silent {
            return;
        }
        let counts = core::array::from_fn(|k| {
            let per = if k < 3 { self.counts_per_newton } else { self.counts_per_newton_metre };
            (reading[k] * per).round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        });
        let record = Record {
            rdt_sequence: self.rdt_sequence,
            ft_sequence: self.ft_sequence,
            status,
            counts,
        };
        if self.socket.send_to(&record.encode(), client).is_ok() {
            self.sent += 1;
        }
        if let Some(left) = self.remaining.as_mut() {
            *left = left.saturating_sub(1);
            if *left == 0 {
                self.client = None;
                self.remaining = None;
            }
        }
    }
}
