//! Modbus TCP exchanges with one device: frames built and parsed by `rmodbus`, carried over a
//! blocking TCP socket with a deadline per exchange (`ppoll`, to the microsecond), one request
//! in flight at a time.
//!
//! A lost connection is not retried inside an exchange: the exchange fails, and the next one
//! connects again once the backoff (doubling from the poll period up to a second) allows. A
//! reply that comes after its exchange gave up is recognised by its transaction id, dropped,
//! and reported ([`Client::late_reply`]): the device answers, only too slowly.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use rmodbus::ModbusProto;
use rmodbus::client::ModbusRequest;
use sandcell_ipc::runtime::wait_readable;

use crate::config::Endpoint;

/// The longest the backoff between connection attempts grows to.
const MAX_BACKOFF: Duration = Duration::from_secs(1);

/// What one exchange could not do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExchangeError {
    /// No connection, and the backoff does not allow a new attempt yet.
    #[error("not connected ({last}); next attempt in {retry_in_ms} ms")]
    BackingOff {
        /// Why the last attempt or connection failed.
        last: String,
        /// Until the next attempt, ms.
        retry_in_ms: u64,
    },
    /// The connection could not be made.
    #[error("cannot connect to {address}: {why}")]
    Connect {
        /// The device's address.
        address: String,
        /// Why.
        why: String,
    },
    /// The connection broke (closed by the device, reset, a write failed).
    #[error("connection to {address} lost: {why}")]
    Connection {
        /// The device's address.
        address: String,
        /// Why.
        why: String,
    },
    /// No reply within the timeout.
    #[error("no reply within {timeout_ms} ms")]
    Timeout {
        /// The exchange's timeout, ms.
        timeout_ms: u64,
    },
    /// The device answered with an exception.
    #[error("{what} {first}..={last}: exception {code:#04x} ({name})")]
    Exception {
        /// What was asked: `read discrete inputs`, `write coil`, …
        what: &'static str,
        /// The first address asked.
        first: u16,
        /// The last address asked.
        last: u16,
        /// The exception code.
        code: u8,
        /// Its name in the Modbus specification.
        name: &'static str,
    },
    /// A reply that is no reply to the request.
    #[error("malformed reply: {0}")]
    Malformed(String),
}

impl ExchangeError {
    /// True when the device answered (an exception): the link itself works.
    pub fn answered(&self) -> bool {
        matches!(self, Self::Exception { .. })
    }
}

/// A reply that came after its exchange had given up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateReply {
    /// How long after its request it came.
    pub after: Duration,
}

/// A Modbus TCP client of one device.
#[derive(Debug)]
pub struct Client {
    endpoint: Endpoint,
    stream: Option<TcpStream>,
    transaction: u16,
    /// The recent requests' transaction ids and send times (for late replies).
    sent: VecDeque<(u16, Instant)>,
    next_attempt: Option<Instant>,
    backoff: Duration,
    last_failure: String,
    late: Option<LateReply>,
    /// Connections made.
    pub connects: u64,
}

impl Client {
    /// A client of `endpoint`; it connects at its first exchange.
    pub fn new(endpoint: Endpoint) -> Self {
        let backoff = Duration::from_millis(endpoint.poll_ms);
        Self {
            endpoint,
            stream: None,
            transaction: 0,
            sent: VecDeque::new(),
            next_attempt: None,
            backoff,
            last_failure: String::new(),
            late: None,
            connects: 0,
        }
    }

    /// The device's address.
    pub fn address(&self) -> &str {
        &self.endpoint.address
    }

    /// True while connected.
    pub fn connected(&self) -> bool {
        self.stream.is_some()
    }

    /// The latest reply that came too late since the last call, if any.
    pub fn late_reply(&mut self) -> Option<LateReply> {
        self.late.take()
    }

    /// Reads `count` coils from `first`.
    pub fn read_coils(&mut self, first: u16, count: u16) -> Result<Vec<bool>, ExchangeError> {
        let (request, reply) = self.exchange("read coils", first, count, |r, buf| {
            r.generate_get_coils(first, count, buf)
        })?;
        let mut bits = Vec::with_capacity(usize::from(count));
        request
            .parse_bool(&reply, &mut bits)
            .map_err(|e| self.refused("read coils", first, count, e))?;
        self.complete("read coils", first, count, bits)
    }

    /// Reads `count` discrete inputs from `first`.
    pub fn read_discrete_inputs(
        &mut self,
        first: u16,
        count: u16,
    ) -> Result<Vec<bool>, ExchangeError> {
        let what = "read discrete inputs";
        let (request, reply) = self
            .exchange(what, first, count, |r, buf| r.generate_get_discretes(first, count, buf))?;
        let mut bits = Vec::with_capacity(usize::from(count));
        request.parse_bool(&reply, &mut bits).map_err(|e| self.refused(what, first, count, e))?;
        self.complete(what, first, count, bits)
    }

    /// Reads `count` holding registers from `first`.
    pub fn read_holding(&mut self, first: u16, count: u16) -> Result<Vec<u16>, ExchangeError> {
        let what = "read holding registers";
        let (request, reply) =
            self.exchange(what, first, count, |r, buf| r.generate_get_holdings(first, count, buf))?;
        let mut words = Vec::with_capacity(usize::from(count));
        request.parse_u16(&reply, &mut words).map_err(|e| self.refused(what, first, count, e))?;
        self.complete(what, first, count, words)
    }

    /// Writes consecutive coils from `first`.
    pub fn write_coils(&mut self, first: u16, values: &[bool]) -> Result<(), ExchangeError> {
        let what = "write coils";
        let count = values.len() as u16;
        let (request, reply) = self
            .exchange(what, first, count, |r, buf| r.generate_set_coils_bulk(first, values, buf))?;
        request.parse_ok(&reply).map_err(|e| self.refused(what, first, count, e))
    }

    /// Writes one holding register.
    pub fn write_holding(&mut self, register: u16, value: u16) -> Result<(), ExchangeError> {
        let what = "write holding register";
        let (request, reply) = self
            .exchange(what, register, 1, |r, buf| r.generate_set_holding(register, value, buf))?;
        request.parse_ok(&reply).map_err(|e| self.refused(what, register, 1, e))
    }

    /// The error of a reply `rmodbus` would not parse (exceptions are taken before): the
    /// connection is dropped, since what follows it cannot be trusted.
    fn refused(
        &mut self,
        what: &'static str,
        first: u16,
        _count: u16,
        error: rmodbus::ErrorKind,
    ) -> ExchangeError {
        self.drop_connection(format!("malformed reply ({error:?})"));
        ExchangeError::Malformed(format!("{what} {first}: {error:?}"))
    }

    /// The values of a read, if the reply holds as many as were asked; a shorter reply is
    /// malformed (and the connection dropped), never a short image.
    fn complete<T>(
        &mut self,
        what: &'static str,
        first: u16,
        count: u16,
        values: Vec<T>,
    ) -> Result<Vec<T>, ExchangeError> {
        if values.len() == usize::from(count) {
            return Ok(values);
        }
        self.drop_connection(format!("a reply with {} of {count} values", values.len()));
        Err(ExchangeError::Malformed(format!(
            "{what} {first}: {} values in the reply, {count} asked",
            values.len()
        )))
    }

    /// One request and its reply: (the request, for parsing; the reply's bytes).
    fn exchange(
        &mut self,
        what: &'static str,
        first: u16,
        count: u16,
        build: impl FnOnce(&mut ModbusRequest, &mut Vec<u8>) -> Result<(), rmodbus::ErrorKind>,
    ) -> Result<(ModbusRequest, Vec<u8>), ExchangeError> {
        self.connect()?;
        self.transaction = self.transaction.wrapping_add(1);
        let mut request = ModbusRequest::new(self.endpoint.unit, ModbusProto::TcpUdp);
        request.tr_id = self.transaction;
        let mut frame = Vec::with_capacity(32);
        build(&mut request, &mut frame)
            .map_err(|e| ExchangeError::Malformed(format!("{what} {first} ({count}): {e:?}")))?;
        let sent_at = Instant::now();
        let timeout = Duration::from_millis(self.endpoint.timeout_ms);
        let deadline = sent_at + timeout;
        let stream = self.stream.as_mut().expect("connected above");
        if let Err(error) = stream.write_all(&frame) {
            return Err(self.connection_lost(error.to_string()));
        }
        self.sent.push_back((self.transaction, sent_at));
        if self.sent.len() > 32 {
            self.sent.pop_front();
        }
        loop {
            match self.read_frame(deadline) {
                Ok(reply) => {
                    let id = u16::from_be_bytes([reply[0], reply[1]]);
                    if id == self.transaction {
                        self.backoff = Duration::from_millis(self.endpoint.poll_ms);
                        // An exception: the function code with its high bit set, then the code.
                        if reply.len() >= 9 && reply[7] & 0x80 != 0 {
                            let code = reply[8];
                            return Err(ExchangeError::Exception {
                                what,
                                first,
                                last: first.saturating_add(count.saturating_sub(1)),
                                code,
                                name: exception_name(code),
                            });
                        }
                        return Ok((request, reply));
                    }
                    match self.sent.iter().find(|(sent, _)| *sent == id) {
                        // An earlier exchange's reply, after that exchange gave up.
                        Some((_, at)) => self.late = Some(LateReply { after: at.elapsed() }),
                        None => {
                            let why = format!("a reply with transaction id {id} nobody asked for");
                            self.drop_connection(why.clone());
                            return Err(ExchangeError::Malformed(why));
                        }
                    }
                }
                Err(ReadError::Timeout { partial: false }) => {
                    return Err(ExchangeError::Timeout { timeout_ms: self.endpoint.timeout_ms });
                }
                Err(ReadError::Timeout { partial: true }) => {
                    // Half a frame: the stream cannot be resynchronised.
                    self.drop_connection("a reply cut off".into());
                    return Err(ExchangeError::Timeout { timeout_ms: self.endpoint.timeout_ms });
                }
                Err(ReadError::Io(why)) => return Err(self.connection_lost(why)),
            }
        }
    }

    fn connect(&mut self) -> Result<(), ExchangeError> {
        if self.stream.is_some() {
            return Ok(());
        }
        let now = Instant::now();
        if let Some(at) = self.next_attempt
            && now < at
        {
            return Err(ExchangeError::BackingOff {
                last: self.last_failure.clone(),
                retry_in_ms: (at - now).as_millis() as u64,
            });
        }
        let timeout = Duration::from_millis(self.endpoint.timeout_ms.max(1));
        let result = resolve(&self.endpoint.address).and_then(|address| {
            let stream =
                TcpStream::connect_timeout(&address, timeout).map_err(|e| e.to_string())?;
            stream.set_nodelay(true).map_err(|e| e.to_string())?;
            stream.set_write_timeout(Some(timeout)).map_err(|e| e.to_string())?;
            Ok(stream)
        });
        match result {
            Ok(stream) => {
                self.stream = Some(stream);
                self.next_attempt = None;
                self.sent.clear();
                self.connects += 1;
                Ok(())
            }
            Err(why) => {
                self.schedule_retry(why.clone());
                Err(ExchangeError::Connect { address: self.endpoint.address.clone(), why })
            }
        }
    }

    fn schedule_retry(&mut self, why: String) {
        self.last_failure = why;
        self.next_attempt = Some(Instant::now() + self.backoff);
        self.backoff = (self.backoff * 2).min(MAX_BACKOFF);
    }

    fn drop_connection(&mut self, why: String) {
        if self.stream.take().is_some() {
            self.schedule_retry(why);
        }
    }

    fn connection_lost(&mut self, why: String) -> ExchangeError {
        self.drop_connection(why.clone());
        ExchangeError::Connection { address: self.endpoint.address.clone(), why }
    }

    /// One Modbus TCP frame (MBAP header and PDU) by `deadline`.
    fn read_frame(&mut self, deadline: Instant) -> Result<Vec<u8>, ReadError> {
        let stream = self.stream.as_mut().expect("connected");
        let mut frame = vec![0u8; 6];
        read_exact_by(stream, &mut frame, deadline, false)?;
        let length = usize::from(u16::from_be_bytes([frame[4], frame[5]]));
        if !(2..=254).contains(&length) || frame[2..4] != [0, 0] {
            return Err(ReadError::Io(format!("not a Modbus TCP frame (header {frame:02x?})")));
        }
        frame.resize(6 + length, 0);
        read_exact_by(stream, &mut frame[6..], deadline, true)?;
        Ok(frame)
    }
}

#[derive(Debug)]
enum ReadError {
    Timeout { partial: bool },
    Io(String),
}

/// Fills `buf` from `stream` by `deadline`; `partial` says whether bytes of the frame were read
/// before `buf`.
fn read_exact_by(
    stream: &mut TcpStream,
    buf: &mut [u8],
    deadline: Instant,
    partial: bool,
) -> Result<(), ReadError> {
    let mut filled = 0;
    while filled < buf.len() {
        let left = deadline.saturating_duration_since(Instant::now());
        if !wait_readable(stream, left).map_err(|e| ReadError::Io(e.to_string()))? {
            if Instant::now() < deadline {
                continue; // a signal: wait again for the time left
            }
            return Err(ReadError::Timeout { partial: partial || filled > 0 });
        }
        match stream.read(&mut buf[filled..]) {
            Ok(0) => return Err(ReadError::Io("closed by the device".into())),
            Ok(n) => filled += n,
            Err(e) if matches!(e.kind(), ErrorKind::Interrupted | ErrorKind::WouldBlock) => {}
            Err(e) => return Err(ReadError::Io(e.to_string())),
        }
    }
    Ok(())
}

fn resolve(address: &str) -> Result<SocketAddr, String> {
    address
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {address}: {e}"))?
        .next()
        .ok_or_else(|| format!("{address} resolves to no address"))
}

/// An exception code's name in the Modbus application protocol specification.
pub fn exception_name(code: u8) -> &'static str {
    match code {
        0x01 => "illegal function",
        0x02 => "illegal data address",
        0x03 => "illegal data value",
        0x04 => "server device failure",
        0x05 => "acknowledge",
        0x06 => "server device busy",
        0x08 => "memory parity error",
        0x0A => "gateway path unavailable",
        0x0B => "gateway target device failed to respond",
        _ => "not a standard exception",
    }
}
