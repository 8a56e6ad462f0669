//! The device's side of Modbus TCP, for a program that stands for a device (the simulator
//! serving its I/O module and converter): a listener on a thread of its own, each connection
//! answered on a thread of its own, frames parsed and answered by `rmodbus` against a sparse
//! [`Image`]. Only the addresses the image holds exist; a request that touches any other is
//! refused with exception 0x02 (illegal data address), as a coupler refuses addresses beyond
//! its terminals, and a write to a point the image marks read-only likewise.
//!
//! The program takes what clients wrote and sets what they read in one step
//! ([`TcpServer::exchange`]), so that a client reading back its write never finds it undone. [`TcpServer::reset`] cuts the link: every connection is reset (a TCP
//! RST) and new ones are reset as they come, for a while.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rmodbus::consts::ModbusFunction;
use rmodbus::server::{ModbusFrame, Read as FrameRead, Write as FrameWrite};
use rmodbus::{ErrorKind as FrameError, ModbusProto};
use sandcell_ipc::runtime::wait_readable;

/// How often the threads look at the stop flag while nothing arrives.
const LOOK: Duration = Duration::from_millis(50);

/// A point of the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Point<T> {
    value: T,
    writable: bool,
}

/// The points a device has: coils, discrete inputs and holding registers by address.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Image {
    coils: BTreeMap<u16, Point<bool>>,
    discrete_inputs: BTreeMap<u16, Point<bool>>,
    holding: BTreeMap<u16, Point<u16>>,
    /// Coils whose state a read-only coil shows again (a coupler's output image).
    mirrors: BTreeMap<u16, u16>,
}

/// A write a client made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Written {
    /// A coil set (function 5 or 15).
    Coil {
        /// Its address.
        address: u16,
        /// Its new value.
        value: bool,
    },
    /// A holding register written (function 6 or 16).
    Holding {
        /// Its address.
        address: u16,
        /// Its new value.
        value: u16,
    },
}

impl Image {
    /// Adds a coil, writable or read-only (an output image shown again elsewhere).
    pub fn coil(&mut self, address: u16, writable: bool) -> &mut Self {
        self.coils.insert(address, Point { value: false, writable });
        self
    }

    /// Adds an output's coil, writable, and the read-only coil at `read_back` that shows its
    /// state again, as couplers mirror their output image (the same coil when equal).
    pub fn mirrored_coil(&mut self, coil: u16, read_back: u16) -> &mut Self {
        self.coil(coil, true);
        if read_back != coil {
            self.coil(read_back, false);
            self.mirrors.insert(coil, read_back);
        }
        self
    }

    /// Adds a discrete input.
    pub fn discrete_input(&mut self, address: u16) -> &mut Self {
        self.discrete_inputs.insert(address, Point { value: false, writable: false });
        self
    }

    /// Adds a holding register, writable or read-only.
    pub fn holding(&mut self, address: u16, writable: bool) -> &mut Self {
        self.holding.insert(address, Point { value: 0, writable });
        self
    }

    /// Sets a coil the image has (others are ignored: the map names them all), and the coil
    /// that mirrors it.
    pub fn set_coil(&mut self, address: u16, value: bool) {
        if let Some(point) = self.coils.get_mut(&address) {
            point.value = value;
        }
        if let Some(mirror) = self.mirrors.get(&address).copied()
            && let Some(point) = self.coils.get_mut(&mirror)
        {
            point.value = value;
        }
    }

    /// Sets a discrete input the image has.
    pub fn set_discrete_input(&mut self, address: u16, value: bool) {
        if let Some(point) = self.discrete_inputs.get_mut(&address) {
            point.value = value;
        }
    }

    /// Sets a holding register the image has.
    pub fn set_holding(&mut self, address: u16, value: u16) {
        if let Some(point) = self.holding.get_mut(&address) {
            point.value = value;
        }
    }

    fn read_bits(
        points: &BTreeMap<u16, Point<bool>>,
        first: u16,
        count: u16,
        buf: &mut [u8],
    ) -> Result<(), FrameError> {
        for k in 0..count {
            let point = first.checked_add(k).and_then(|a| points.get(&a));
            let point = point.ok_or(FrameError::IllegalDataAddress)?;
            if point.value {
                buf[usize::from(k / 8)] |= 1 << (k % 8);
            }
        }
        Ok(())
    }

    fn read(&self, read: FrameRead<'_>, function: ModbusFunction) -> Result<(), FrameError> {
        match read {
            FrameRead::Bits(bits) if function == ModbusFunction::GetDiscretes => {
                Self::read_bits(&self.discrete_inputs, bits.address, bits.count, bits.buf)
            }
            FrameRead::Bits(bits) => {
                Self::read_bits(&self.coils, bits.address, bits.count, bits.buf)
            }
            // A device of discrete points and holding registers has no input registers.
            FrameRead::Words(_) if function == ModbusFunction::GetInputs => {
                Err(FrameError::IllegalDataAddress)
            }
            FrameRead::Words(words) => {
                for k in 0..words.count {
                    let point = words.address.checked_add(k).and_then(|a| self.holding.get(&a));
                    let value = point.ok_or(FrameError::IllegalDataAddress)?.value;
                    let at = usize::from(k) * 2;
                    words.buf[at..at + 2].copy_from_slice(&value.to_be_bytes());
                }
                Ok(())
            }
        }
    }

    /// Applies a write, all or nothing; the points written are added to `writes`.
    fn write(
        &mut self,
        write: FrameWrite<'_>,
        writes: &mut Vec<Written>,
    ) -> Result<(), FrameError> {
        match write {
            FrameWrite::Bits(bits) => {
                let values: Vec<(u16, bool)> = (0..bits.count)
                    .map(|k| {
                        let address = bits.address.checked_add(k);
                        let point = address.and_then(|a| self.coils.get(&a).map(|p| (a, p)));
                        match point {
                            Some((a, p)) if p.writable => {
                                let byte = bits.data.get(usize::from(k / 8)).copied().unwrap_or(0);
                                Ok((a, byte & (1 << (k % 8)) != 0))
                            }
                            _ => Err(FrameError::IllegalDataAddress),
                        }
                    })
                    .collect::<Result<_, _>>()?;
                for (address, value) in values {
                    self.set_coil(address, value);
                    writes.push(Written::Coil { address, value });
                }
            }
            FrameWrite::Words(words) => {
                let values: Vec<(u16, u16)> = (0..words.count)
                    .map(|k| {
                        let address = words.address.checked_add(k);
                        let point = address.and_then(|a| self.holding.get(&a).map(|p| (a, p)));
                        let at = usize::from(k) * 2;
                        match (point, words.data.get(at..at + 2)) {
                            (Some((a, p)), Some(bytes)) if p.writable => {
                                Ok((a, u16::from_be_bytes([bytes[0], bytes[1]])))
                            }
                            _ => Err(FrameError::IllegalDataAddress),
                        }
                    })
                    .collect::<Result<_, _>>()?;
                for (address, value) in values {
                    self.set_holding(address, value);
                    writes.push(Written::Holding { address, value });
                }
            }
        }
        Ok(())
    }
}

/// What the threads share.
#[derive(Debug)]
struct Shared {
    unit: u8,
    image: Mutex<(Image, Vec<Written>)>,
    stop: AtomicBool,
    /// Until when connections are reset (none: not cut).
    cut_until: Mutex<Option<Instant>>,
    /// Bumped by each cut: a connection made before it is reset.
    cut: AtomicU64,
    /// The open connections (clones), to wake and reset them at a cut.
    connections: Mutex<Vec<TcpStream>>,
}

impl Shared {
    fn image(&self) -> MutexGuard<'_, (Image, Vec<Written>)> {
        self.image.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn cut_now(&self) -> bool {
        let mut until = self.cut_until.lock().unwrap_or_else(|e| e.into_inner());
        match *until {
            Some(t) if Instant::now() < t => true,
            Some(_) => {
                *until = None;
                false
            }
            None => false,
        }
    }
}

/// A Modbus TCP server of one device.
#[derive(Debug)]
pub struct TcpServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    listener: Option<JoinHandle<()>>,
}

impl TcpServer {
    /// Listens on `bind` as unit `unit` with the points of `image`.
    pub fn bind(bind: SocketAddr, unit: u8, image: Image) -> std::io::Result<Self> {
        let listener = TcpListener::bind(bind)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            unit,
            image: Mutex::new((image, Vec::new())),
            stop: AtomicBool::new(false),
            cut_until: Mutex::new(None),
            cut: AtomicU64::new(0),
            connections: Mutex::new(Vec::new()),
        });
        let thread_shared = shared.clone();
        let listener = std::thread::Builder::new()
            .name(format!("modbus {addr}"))
            .spawn(move || accept_loop(&listener, &thread_shared))?;
        Ok(Self { addr, shared, listener: Some(listener) })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Hands `step` the writes clients made since the last exchange, in order, and the image
    /// to change (what clients read next), with no request answered meanwhile.
    pub fn exchange<R>(&self, step: impl FnOnce(Vec<Written>, &mut Image) -> R) -> R {
        let mut guard = self.shared.image();
        let (image, writes) = &mut *guard;
        step(std::mem::take(writes), image)
    }

    /// Cuts the link for `duration`: every connection is reset now, and each new one as it
    /// comes until the time is up.
    pub fn reset(&self, duration: Duration) {
        *self.shared.cut_until.lock().unwrap_or_else(|e| e.into_inner()) =
            Some(Instant::now() + duration);
        self.shared.cut.fetch_add(1, Ordering::Relaxed);
        let connections =
            std::mem::take(&mut *self.shared.connections.lock().unwrap_or_else(|e| e.into_inner()));
        for stream in connections {
            reset_on_close(&stream);
            // Wakes its thread, which then closes its handle: with no linger, a reset.
            let _ = stream.shutdown(Shutdown::Read);
        }
        tracing::info!(addr = %self.addr, ms = duration.as_millis() as u64, "link cut: connections reset");
    }
}

impl Drop for TcpServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for stream in self.shared.connections.lock().unwrap_or_else(|e| e.into_inner()).iter() {
            let _ = stream.shutdown(Shutdown::Both);
        }
        if let Some(listener) = self.listener.take() {
            let _ = listener.join();
        }
    }
}

/// Makes the socket's close a reset (SO_LINGER with a zero time-out) instead of a FIN.
fn reset_on_close(stream: &TcpStream) {
    let linger = libc::linger { l_onoff: 1, l_linger: 0 };
    // SAFETY: a valid socket descriptor and a linger struct of the size given.
    unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_LINGER,
            (&raw const linger).cast(),
            core::mem::size_of::<libc::linger>() as libc::socklen_t,
        );
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    let mut threads: Vec<JoinHandle<()>> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        match wait_readable(listener, LOOK) {
            Ok(true) => {}
            Ok(false) => continue,
            Err(error) => {
                tracing::error!(%error, "modbus server: waiting for connections failed");
                break;
            }
        }
        let (stream, peer) = match listener.accept() {
            Ok(accepted) => accepted,
            Err(e) if e.kind() == ErrorKind::WouldBlock => continue,
            Err(error) => {
                tracing::warn!(%error, "modbus server: accept failed");
                continue;
            }
        };
        if shared.cut_now() {
            reset_on_close(&stream);
            continue;
        }
        let _ = stream.set_nodelay(true);
        let _ = stream.set_nonblocking(false);
        if let Ok(clone) = stream.try_clone() {
            shared.connections.lock().unwrap_or_else(|e| e.into_inner()).push(clone);
        }
        let (shared, cut) = (shared.clone(), shared.cut.load(Ordering::Relaxed));
        let spawned = std::thread::Builder::new()
            .name(format!("modbus {peer}"))
            .spawn(move || serve_connection(stream, &shared, cut));
        match spawned {
            Ok(handle) => threads.push(handle),
            Err(error) => tracing::warn!(%error, "modbus server: no thread for a connection"),
        }
        threads.retain(|t| !t.is_finished());
    }
    for thread in threads {
        let _ = thread.join();
    }
}

/// Answers one connection's requests until the client closes it, it breaks, the link is cut
/// or the server stops.
fn serve_connection(mut stream: TcpStream, shared: &Shared, cut: u64) {
    let mut buf = [0u8; 260];
    let mut have = 0usize;
    let mut response = Vec::with_capacity(260);
    loop {
        if shared.stop.load(Ordering::Relaxed) || shared.cut.load(Ordering::Relaxed) != cut {
            break;
        }
        match wait_readable(&stream, LOOK) {
            Ok(true) => {}
            Ok(false) => continue,
            Err(_) => break,
        }
        match stream.read(&mut buf[have..]) {
            Ok(0) | Err(_) => break,
            Ok(n) => have += n,
        }
        // Every whole frame received: MBAP header (7 bytes with the unit) and its length.
        while have >= 6 {
            let length = usize::from(u16::from_be_bytes([buf[4], buf[5]]));
            if !(2..=254).contains(&length) {
                tracing::debug!(length, "modbus server: not a Modbus TCP frame; closing");
                return;
            }
            let total = 6 + length;
            if have < total {
                break;
            }
            answer(&buf[..total], shared, &mut response);
            if !response.is_empty() && stream.write_all(&response).is_err() {
                return;
            }
            buf.copy_within(total..have, 0);
            have -= total;
        }
    }
    if shared.cut.load(Ordering::Relaxed) != cut {
        reset_on_close(&stream);
    }
}

/// The response to one frame (empty: none is due, e.g. another unit's).
fn answer(frame: &[u8], shared: &Shared, response: &mut Vec<u8>) {
    let mut parsed = ModbusFrame::new(shared.unit, frame, ModbusProto::TcpUdp, response);
    if parsed.parse().is_err() {
        parsed.response.clear();
        return;
    }
    if parsed.processing_required {
        let mut guard = shared.image();
        let (image, writes) = &mut *guard;
        let done = if parsed.readonly {
            let function = parsed.func;
            let result = match parsed.get_external_read() {
                Ok(read) => image.read(read, function),
                Err(e) => Err(e),
            };
            parsed.process_external_read(result)
        } else {
            let result = match parsed.get_external_write() {
                Ok(write) => image.write(write, writes),
                Err(e) => Err(e),
            };
            parsed.process_external_write(result)
        };
        if done.is_err() {
            parsed.response.clear();
            return;
        }
    }
    if parsed.response_required {
        if parsed.finalize_response().is_err() {
            parsed.response.clear();
        }
    } else {
        parsed.response.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::{Client, ExchangeError};
    use crate::config::Endpoint;

    fn client(addr: SocketAddr) -> Client {
        Client::new(Endpoint {
            address: addr.to_string(),
            unit: 1,
            poll_ms: 10,
            timeout_ms: 500,
            lost_after_polls: 3,
        })
    }

    fn server() -> TcpServer {
        let mut image = Image::default();
        image.discrete_input(0).discrete_input(1).discrete_input(2);
        image.mirrored_coil(0, 512).mirrored_coil(1, 513);
        image.holding(0, true).holding(1, true).holding(50, false);
        TcpServer::bind("127.0.0.1:0".parse().unwrap(), 1, image).unwrap()
    }

    #[test]
    fn a_client_reads_and_writes_the_points_of_the_image_and_nothing_else() {
        let server = server();
        let mut c = client(server.addr());
        server.exchange(|_, image| {
            image.set_discrete_input(1, true);
            image.set_holding(50, 0x1234);
        });
        let writes = || server.exchange(|writes, _| writes);
        assert_eq!(c.read_discrete_inputs(0, 3).unwrap(), [false, true, false]);
        c.write_coils(0, &[true, false]).unwrap();
        assert_eq!(
            writes(),
            [Written::Coil { address: 0, value: true }, Written::Coil { address: 1, value: false }]
        );
        assert_eq!(c.read_coils(0, 2).unwrap(), [true, false]);
        assert_eq!(c.read_coils(512, 2).unwrap(), [true, false], "the output image mirrored");
        c.write_holding(1, 4321).unwrap();
        assert_eq!(writes(), [Written::Holding { address: 1, value: 4321 }]);
        assert_eq!(c.read_holding(0, 2).unwrap(), [0, 4321]);
        assert_eq!(c.read_holding(50, 1).unwrap(), [0x1234]);
        // Beyond the image, or a read-only point written: exception 2, nothing written.
        let refused = |e: ExchangeError| matches!(e, ExchangeError::Exception { code: 2, .. });
        assert!(refused(c.read_discrete_inputs(0, 4).unwrap_err()));
        assert!(refused(c.read_holding(2, 1).unwrap_err()));
        assert!(refused(c.write_holding(50, 1).unwrap_err()));
        assert!(refused(c.write_coils(512, &[true]).unwrap_err()));
        assert!(refused(c.write_coils(1, &[true, true]).unwrap_err()), "coil 2 is not there");
        assert!(c.read_coils(0, 3).is_err(), "coil 2 is not there");
        assert!(writes().is_empty());
        assert_eq!(c.read_coils(1, 1).unwrap(), [false], "all or nothing");
    }

    #[test]
    fn a_reset_drops_the_connections_and_refuses_new_ones_until_its_time_is_up() {
        let server = server();
        let mut c = client(server.addr());
        c.read_holding(0, 1).unwrap();
        server.reset(Duration::from_millis(300));
        let deadline = Instant::now() + Duration::from_secs(5);
        // The reset reaches the client at its next exchange (or the one after: the first
        // may still find the socket open).
        let mut failed = false;
        while Instant::now() < deadline && !failed {
            failed = c.read_holding(0, 1).is_err();
        }
        assert!(failed, "the link was never cut");
        // Answered again once the cut is over (the client's backoff allowing).
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            assert!(Instant::now() < deadline, "never answered again after the cut");
            if c.read_holding(0, 1).is_ok() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(c.connects >= 2, "connected again");
    }
}
