//! The EtherCAT segment through ethercrab: start-up (scan, identities checked against the
//! config, the PDO mapping and cyclic synchronous torque configured over CoE in PRE-OP, the
//! sync manager watchdog set, OP) and the process-data exchange.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ethercrab::error::{Error as CrabError, MailboxError};
use ethercrab::std::ethercat_now;
use ethercrab::{
    MainDevice, MainDeviceConfig, PduRx, PduStorage, PduTx, SubDeviceGroup, Timeouts,
    subdevice_group,
};
use thiserror::Error;

use super::axis::{INPUT_BYTES, Inputs, OUTPUT_BYTES, Outputs, RX_MAPPING, TX_MAPPING};
use super::config::EthercatConfig;
use crate::cia402::{MODE_CST, index as obj};
use crate::emulator::sii::Identity;
use crate::link::{LinkError, RawLink};

/// A start-up frame (a scan, an SDO, a state change) not back within this is lost; the
/// cycle's frames have the config's own `frame-timeout-ms`.
const START_FRAME_TIMEOUT: Duration = Duration::from_millis(100);
/// SubDevices a segment may have.
const MAX_SUBDEVICES: usize = 16;
/// Process data of the whole group, bytes.
const PDI_LEN: usize = 256;
/// Frames in flight and their size.
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

/// The ESC register of the sync manager watchdog time (units of the watchdog divider: 100 µs
/// by default).
const SM_WATCHDOG_REGISTER: u16 = 0x0420;
/// The ESC registers of the AL control, and of distributed clocks: the receive-time latch
/// (a write latches), the local time the latch took, the system time.
const AL_CONTROL_REGISTER: u16 = 0x0120;
const DC_RECEIVE_TIME_REGISTER: u16 = 0x0900;
const DC_RECEIVE_TIME_ECAT_REGISTER: u16 = 0x0918;
const DC_SYSTEM_TIME_REGISTER: u16 = 0x0910;
/// AL control: OP, with the error acknowledged.
const AL_OP_ACK: u16 = 0x08 | 0x10;

/// Why the segment did not start.
#[derive(Debug, Error)]
pub enum StartError {
    /// No such interface.
    #[error("network interface {0:?} not found: name the EtherCAT port (`ip link`)")]
    NoInterface(String),
    /// The raw socket could not be opened.
    #[error(
        "raw socket on {interface:?}: {source} (EtherCAT needs CAP_NET_RAW: run as root or grant it)"
    )]
    Socket {
        /// The interface.
        interface: String,
        /// The system's error.
        source: std::io::Error,
    },
    /// The scan failed (no SubDevice answered, or the segment is broken).
    #[error(
        "scanning the EtherCAT segment on {interface:?}: {error} (is the segment connected and powered?)"
    )]
    Scan {
        /// The interface.
        interface: String,
        /// ethercrab's error.
        error: String,
    },
    /// An axis's SubDevice is not on the segment.
    #[error(
        "axes[{axis}]: no SubDevice {wanted} on the segment ({found} found): check the cabling and the config's position or alias"
    )]
    Missing {
        /// The axis.
        axis: usize,
        /// What the config names ("at position 3", "with alias 7").
        wanted: String,
        /// SubDevices found.
        found: usize,
    },
    /// An axis's SubDevice is another device.
    #[error(
        "axes[{axis}]: the SubDevice at position {position} ({name}) is {found}, the config wants {wanted}: another drive on that port, or the config is wrong"
    )]
    Identity {
        /// The axis.
        axis: usize,
        /// Its position.
        position: usize,
        /// Its name.
        name: String,
        /// Its identity.
        found: String,
        /// The config's.
        wanted: String,
    },
    /// Configuring a drive over CoE failed.
    #[error("axes[{axis}]: writing {index:#06x}:{sub:02} over CoE: {error}")]
    Sdo {
        /// The axis.
        axis: usize,
        /// The object.
        index: u16,
        /// Its sub-index.
        sub: u8,
        /// What went wrong.
        error: String,
    },
    /// A state change failed.
    #[error("bringing the segment to {state}: {error}")]
    State {
        /// The state.
        state: &'static str,
        /// What went wrong.
        error: String,
    },
}

/// What a scan finds of one SubDevice.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    /// Its position on the line.
    pub position: usize,
    /// Its configured station address.
    pub address: u16,
    /// Its station alias.
    pub alias: u16,
    /// Its identity.
    pub identity: Identity,
    /// Its name (SII).
    pub name: String,
    /// Its AL state and status code.
    pub state: String,
    pub al_status: u16,
}

fn identity_text(identity: &Identity, serial: bool) -> String {
    let mut text = format!(
        "vendor {:#010x} product {:#010x} revision {:#010x}",
        identity.vendor, identity.product, identity.revision
    );
    if serial {
        text.push_str(&format!(" serial {}", identity.serial));
    }
    text
}

/// The ethercrab MainDevice and its TX/RX thread.
struct Main {
    maindevice: Arc<MainDevice<'static>>,
    /// Held by the TX/RX thread while it hands a frame on (sends one, or takes a reply in):
    /// an exchange that gives up its frame drops it only between two such steps (see
    /// [`Main::within`]).
    moving: Arc<Mutex<()>>,
}

impl Main {
    fn open(config: &EthercatConfig) -> Result<Self, StartError> {
        let interface = config.interface.clone();
        let name = std::ffi::CString::new(interface.clone())
            .map_err(|_| StartError::NoInterface(interface.clone()))?;
        // SAFETY: a NUL-terminated name.
        if unsafe { libc::if_nametoindex(name.as_ptr()) } == 0 {
            return Err(StartError::NoInterface(interface));
        }
        let timeouts = Timeouts {
            wait_loop_delay: Duration::from_millis(1),
            mailbox_response: Duration::from_millis(1000),
            // A frame not back within this is lost (a cut cable, a segment that stopped); the
            // cycle's own lateness is counted by the driver, not here. No retries: in lockstep
            // a frame sent twice would step the plant twice.
            pdu: Duration::from_millis(config.frame_timeout_ms).max(START_FRAME_TIMEOUT),
            ..Timeouts::default()
        };
        let dc_iterations = if config.distributed_clocks { 1000 } else { 0 };
        let main_config = MainDeviceConfig {
            dc_static_sync_iterations: dc_iterations,
            ..MainDeviceConfig::default()
        };
        let socket = |source| StartError::Socket { interface: config.interface.clone(), source };
        let link = RawLink::open(&config.interface).map_err(|e| match e {
            LinkError::NoInterface(name) => StartError::NoInterface(name),
            LinkError::Socket { source, .. } => socket(source),
        })?;
        Self::over(link, timeouts, main_config).map_err(socket)
    }

    /// A MainDevice whose frames go over `wire`, moved by a TX/RX thread of its own.
    fn over(
        wire: impl Wire,
        timeouts: Timeouts,
        config: MainDeviceConfig,
    ) -> std::io::Result<Self> {
        // One storage per segment, for the process's life (ethercrab's PDU loop borrows it).
        let storage: &'static PduStorage<MAX_FRAMES, MAX_PDU_DATA> =
            Box::leak(Box::new(PduStorage::new()));
        let (tx, rx, pdu_loop) = storage
            .try_split()
            .map_err(|()| std::io::Error::other("the PDU storage was split twice"))?;
        let maindevice = Arc::new(MainDevice::new(pdu_loop, timeouts, config));
        let moving = Arc::new(Mutex::new(()));
        let wake = Wake::new()?;
        let held = Arc::clone(&moving);
        std::thread::Builder::new()
            .name("ethercat-txrx".into())
            .spawn(move || move_frames(&wire, &wake, &held, tx, rx))?;
        Ok(Self { maindevice, moving })
    }

    /// Runs `future` (an exchange of frames) until it ends or `deadline` passes: `None` when
    /// it did not end in time. Giving a frame up, ethercrab frees its slot; had it freed it
    /// while the TX/RX thread was sending the frame (a thread held up by the host for longer
    /// than the frame's time), the thread would mark it sent afterwards, take its reply into a
    /// slot no one reads, and that slot would claim every later reply with the same PDU index:
    /// a frame lost every 256 PDUs for good. So the future is dropped only while that thread
    /// is between frames.
    fn within<F: std::future::Future>(&self, deadline: Instant, future: F) -> Option<F::Output> {
        // Declared before the future: dropped after it.
        let _between_frames;
        let mut future = std::pin::pin!(future);
        let ended = block(futures_lite::future::or(async { Some(future.as_mut().await) }, async {
            async_io::Timer::at(deadline).await;
            None
        }));
        _between_frames = ended
            .is_none()
            .then(|| self.moving.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
        ended
    }
}

/// What the TX/RX thread moves frames over: the segment's raw link.
trait Wire: Send + 'static {
    /// Sends one frame (Ethernet header on); a frame the link loses is not an error.
    fn send(&self, frame: &[u8]) -> std::io::Result<()>;
    /// One frame that came in, if one is waiting.
    fn receive(&self, buffer: &mut [u8]) -> std::io::Result<Option<usize>>;
    /// The descriptor to wait on for frames coming in.
    fn fd(&self) -> std::os::fd::BorrowedFd<'_>;
}

impl Wire for RawLink {
    fn send(&self, frame: &[u8]) -> std::io::Result<()> {
        RawLink::send(self, frame)
    }

    fn receive(&self, buffer: &mut [u8]) -> std::io::Result<Option<usize>> {
        RawLink::receive(self, buffer, Duration::ZERO)
    }

    fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        RawLink::fd(self)
    }
}

/// Wakes the TX/RX thread when ethercrab has a frame to send: an eventfd it waits on beside
/// the socket.
struct Wake(std::os::fd::OwnedFd);

impl Wake {
    fn new() -> std::io::Result<Self> {
        use std::os::fd::FromRawFd;
        // SAFETY: plain syscall; the descriptor is owned below.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: a fresh descriptor of this process.
        Ok(Self(unsafe { std::os::fd::OwnedFd::from_raw_fd(fd) }))
    }

    fn raw(&self) -> libc::c_int {
        use std::os::fd::AsRawFd;
        self.0.as_raw_fd()
    }

    /// Clears the wake-ups so far.
    fn clear(&self) {
        let mut count = [0u8; 8];
        // SAFETY: an 8-byte buffer for an eventfd read; EAGAIN when none is pending.
        unsafe { libc::read(self.raw(), count.as_mut_ptr().cast(), count.len()) };
    }
}

/// The waker ethercrab calls: writes the eventfd.
struct Waking(libc::c_int);

impl std::task::Wake for Waking {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }

    fn wake_by_ref(self: &Arc<Self>) {
        let one = 1u64.to_ne_bytes();
        // SAFETY: an 8-byte write to an eventfd the TX/RX thread keeps open for the process's
        // life (it never ends while ethercrab runs).
        unsafe { libc::write(self.0, one.as_ptr().cast(), one.len()) };
    }
}

/// The TX/RX thread: sends every frame ethercrab queues and hands every frame that comes back
/// to it, on the segment's raw link. A link that is down loses the frames it would carry (the
/// exchange that sent them times out), as a cut cable does, and the thread goes on: once the
/// link is back, so are the exchanges.
fn move_frames(
    link: &impl Wire,
    wake: &Wake,
    moving: &Mutex<()>,
    mut tx: PduTx<'static>,
    mut rx: PduRx<'static>,
) {
    use std::os::fd::AsRawFd;
    let hold = || moving.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let waker = std::task::Waker::from(Arc::new(Waking(wake.raw())));
    let mut buffer = vec![0u8; 2048];
    let mut failed_sends = 0u64;
    while !tx.should_exit() {
        // Registered again every time: a wake-up takes the waker.
        tx.replace_waker(&waker);
        loop {
            let _moving = hold();
            let Some(frame) = tx.next_sendable_frame() else { break };
            let sent = frame.send_blocking(|data| match link.send(data) {
                Ok(()) => Ok(data.len()),
                Err(error) => {
                    // Counted as lost, not sent again: in lockstep a frame sent twice would
                    // step the plant twice.
                    failed_sends += 1;
                    if failed_sends == 1 || failed_sends.is_power_of_two() {
                        tracing::warn!(%error, failed_sends, "an EtherCAT frame could not be sent");
                    }
                    Ok(data.len())
                }
            });
            if let Err(error) = sent {
                tracing::debug!(?error, "frame not sent");
            }
        }
        let mut fds = [
            libc::pollfd { fd: link.fd().as_raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: wake.raw(), events: libc::POLLIN, revents: 0 },
        ];
        // SAFETY: two valid pollfds for the duration of the call.
        let ready = unsafe { libc::poll(fds.as_mut_ptr(), 2, 10) };
        if ready <= 0 {
            continue;
        }
        if fds[1].revents != 0 {
            wake.clear();
        }
        if fds[0].revents != 0 {
            loop {
                match link.receive(&mut buffer) {
                    Ok(Some(len)) => {
                        let _moving = hold();
                        if let Err(error) = rx.receive_frame(&buffer[..len]) {
                            tracing::debug!(?error, "a frame that is not a reply was ignored");
                        }
                    }
                    Ok(None) => break,
                    Err(error) => {
                        tracing::warn!(%error, "receiving EtherCAT frames");
                        std::thread::sleep(Duration::from_millis(1));
                        break;
                    }
                }
            }
        }
    }
}

type PreOpGroup =
    SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, subdevice_group::PreOp>;
type OpGroup = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, subdevice_group::Op>;

/// Scans the segment; a segment that does not answer is scanned again until `wait` is over
/// (drives that power up after the cell PC, a simulator starting beside the driver).
fn scan_group(main: &Main, interface: &str, wait: Duration) -> Result<PreOpGroup, StartError> {
    let deadline = std::time::Instant::now() + wait;
    let mut said = false;
    loop {
        let scanned = futures_lite::future::block_on(
            main.maindevice.init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now),
        );
        match scanned {
            Ok(group) => return Ok(group),
            Err(error) if std::time::Instant::now() < deadline => {
                if !said {
                    tracing::info!(interface, error = %describe(&error), "the segment does not answer yet: scanning again");
                    said = true;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(error) => {
                return Err(StartError::Scan {
                    interface: interface.to_owned(),
                    error: describe(&error),
                });
            }
        }
    }
}

/// Runs one of ethercrab's futures to its end on this thread.
fn block<F: std::future::Future>(future: F) -> F::Output {
    futures_lite::future::block_on(future)
}

/// What ethercrab's error says, with an SDO abort's code named.
fn describe(error: &CrabError) -> String {
    match error {
        CrabError::Mailbox(MailboxError::Aborted { code, .. }) => format!("SDO abort: {code}"),
        other => format!("{other}"),
    }
}

/// Lists the SubDevices of the segment on `config.interface` (`sandcell ethercat scan`); the
/// scan takes them to PRE-OP.
pub fn scan(config: &EthercatConfig) -> Result<Vec<Found>, StartError> {
    let main = Main::open(config)?;
    let group = scan_group(&main, &config.interface, Duration::ZERO)?;
    let md = &main.maindevice;
    let mut found = Vec::new();
    for (position, sub) in group.iter(md).enumerate() {
        let id = sub.identity();
        let (state, code) = futures_lite::future::block_on(sub.status())
            .map(|(s, c)| (format!("{s}"), u16::from(c)))
            .unwrap_or_else(|e| (format!("unknown ({e})"), 0));
        found.push(Found {
            position,
            address: sub.configured_address(),
            alias: sub.alias_address(),
            identity: Identity {
                vendor: id.vendor_id,
                product: id.product_id,
                revision: id.revision,
                serial: id.serial,
            },
            name: sub.name().to_owned(),
            state,
            al_status: code,
        });
    }
    Ok(found)
}

/// The segment in OP, the axes' drives in joint order.
pub struct Bus {
    main: Main,
    group: OpGroup,
    /// Per axis, its SubDevice's index in the group.
    order: Vec<usize>,
    /// The working counter an exchange must come back with.
    pub expected_wkc: u16,
    /// An exchange not back within this is lost.
    frame_timeout: Duration,
    /// The distributed clocks' reference: its system time less its local time, when the
    /// segment has one.
    dc_offset: Option<u64>,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("order", &self.order)
            .field("expected_wkc", &self.expected_wkc)
            .finish()
    }
}

/// One exchange's result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exchanged {
    /// The working counter.
    pub wkc: u16,
    /// Per axis, its inputs.
    pub inputs: Vec<Inputs>,
    /// Per axis, whether its SubDevice reported OP.
    pub in_op: Vec<bool>,
    /// The reference clock's local time at the exchange, ns: the system time the frame read
    /// less the system-to-local difference measured at start (`None` without distributed
    /// clocks). Emulated drives in lockstep run their reference clock on cell time, so this is
    /// the cell time of the inputs.
    pub reference_time_ns: Option<u64>,
}

impl Bus {
    /// Starts the segment: scans it (for `start-timeout-ms` until it answers), checks every
    /// axis's SubDevice, configures the drives in PRE-OP and brings the segment to OP.
    pub fn start(config: &EthercatConfig) -> Result<Self, StartError> {
        let main = Main::open(config)?;
        let wait = Duration::from_millis(config.start_timeout_ms);
        let group = scan_group(&main, &config.interface, wait)?;
        let md = &main.maindevice;
        let devices: Vec<_> = group.iter(md).collect();
        let mut order = Vec::with_capacity(config.axes.len());
        for (axis, wanted) in config.axes.iter().enumerate() {
            let at = match (wanted.position, wanted.alias) {
                (Some(position), _) => {
                    devices.get(usize::from(position)).map(|_| usize::from(position))
                }
                (None, Some(alias)) => devices.iter().position(|d| d.alias_address() == alias),
                (None, None) => None,
            };
            let Some(at) = at else {
                let wanted = match (wanted.position, wanted.alias) {
                    (Some(p), _) => format!("at position {p}"),
                    (None, Some(a)) => format!("with alias {a}"),
                    (None, None) => "named".to_owned(),
                };
                return Err(StartError::Missing { axis, wanted, found: devices.len() });
            };
            let id = devices[at].identity();
            let found = Identity {
                vendor: id.vendor_id,
                product: id.product_id,
                revision: id.revision,
                serial: id.serial,
            };
            let want = wanted.identity;
            if (found.vendor, found.product, found.revision)
                != (want.vendor, want.product, want.revision)
            {
                return Err(StartError::Identity {
                    axis,
                    position: at,
                    name: devices[at].name().to_owned(),
                    found: identity_text(&found, true),
                    wanted: identity_text(&want, false),
                });
            }
            order.push(at);
        }
        for (axis, (&at, wanted)) in order.iter().zip(&config.axes).enumerate() {
            let device = &devices[at];
            let write = |index: u16, sub: u8, result: Result<(), CrabError>| {
                result.map_err(|e| StartError::Sdo { axis, index, sub, error: describe(&e) })
            };
            for (assign, pdo, mapping) in [
                (obj::SM2_ASSIGN, obj::RXPDO_MAPPING, &RX_MAPPING[..]),
                (obj::SM3_ASSIGN, obj::TXPDO_MAPPING, &TX_MAPPING[..]),
            ] {
                write(assign, 0, block(device.sdo_write(assign, 0, 0u8)))?;
                write(pdo, 0, block(device.sdo_write(pdo, 0, 0u8)))?;
                for (k, mapped) in mapping.iter().enumerate() {
                    let sub = k as u8 + 1;
                    write(pdo, sub, block(device.sdo_write(pdo, sub, mapped.word())))?;
                }
                write(pdo, 0, block(device.sdo_write(pdo, 0, mapping.len() as u8)))?;
                write(assign, 1, block(device.sdo_write(assign, 1, pdo)))?;
                write(assign, 0, block(device.sdo_write(assign, 0, 1u8)))?;
            }
            write(
                obj::MODES_OF_OPERATION,
                0,
                block(device.sdo_write(obj::MODES_OF_OPERATION, 0, MODE_CST)),
            )?;
            write(
                obj::MAX_TORQUE,
                0,
                block(device.sdo_write(obj::MAX_TORQUE, 0, wanted.max_torque_per_mille)),
            )?;
            let units = (config.sm_watchdog_ms * 10).min(u64::from(u16::MAX)) as u16;
            block(device.register_write(SM_WATCHDOG_REGISTER, units)).map_err(|e| {
                StartError::Sdo { axis, index: SM_WATCHDOG_REGISTER, sub: 0, error: describe(&e) }
            })?;
        }
        drop(devices);
        let group = futures_lite::future::block_on(group.into_op(md))
            .map_err(|e| StartError::State { state: "OP", error: describe(&e) })?;
        let subdevices = group.len() as u16;
        // The reference clock is the first SubDevice with distributed clocks (as ethercrab
        // chose it at the scan).
        let reference = group.iter(md).find(|d| d.dc_support().any());
        // Its local time, latched, against its system time: exact while the segment's time
        // stands between frames, as the emulated drives' does in lockstep (where the local
        // time is cell time); a real segment's clock moves on between the two reads, and its
        // states are stamped with the host's clock instead.
        let dc_offset = match reference {
            Some(device) => {
                let clock = |e: CrabError| StartError::State {
                    state: "OP",
                    error: format!("reading the reference clock: {}", describe(&e)),
                };
                block(device.register_write(DC_RECEIVE_TIME_REGISTER, 0u32)).map_err(clock)?;
                let local = block(device.register_read::<u64>(DC_RECEIVE_TIME_ECAT_REGISTER))
                    .map_err(clock)?;
                let system =
                    block(device.register_read::<u64>(DC_SYSTEM_TIME_REGISTER)).map_err(clock)?;
                Some(system.wrapping_sub(local))
            }
            None => None,
        };
        let frame_timeout = Duration::from_millis(config.frame_timeout_ms);
        let bus =
            Self { main, group, order, expected_wkc: 3 * subdevices, frame_timeout, dc_offset };
        // Every SubDevice's outputs: its controlword 0 (disable voltage), until the cycle runs.
        for at in 0..bus.group.len() {
            if let Ok(device) = bus.group.subdevice(&bus.main.maindevice, at) {
                device.outputs_raw_mut().iter_mut().for_each(|b| *b = 0);
            }
        }
        Ok(bus)
    }

    /// One process-data exchange: `outputs` per axis out, every axis's inputs back. An error
    /// when the frame did not come back (a cut cable, a hung segment).
    pub fn exchange(&mut self, outputs: &[Outputs]) -> Result<Exchanged, String> {
        let md = &self.main.maindevice;
        for (&at, out) in self.order.iter().zip(outputs) {
            let device = self.group.subdevice(md, at).map_err(|e| describe(&e))?;
            let mut raw = device.outputs_raw_mut();
            if raw.len() >= OUTPUT_BYTES {
                out.pack(&mut raw[..OUTPUT_BYTES]);
            }
        }
        // The frame's own deadline: a lost frame costs a cycle or two, not the start-up's
        // patience.
        let deadline = Instant::now() + self.frame_timeout;
        let response = self
            .main
            .within(deadline, self.group.tx_rx_sync_system_time(md))
            .ok_or_else(|| format!("no reply within {} ms", self.frame_timeout.as_millis()))?
            .map_err(|e| describe(&e))?;
        let reference_time_ns = match (response.extra, self.dc_offset) {
            (Some(system), Some(offset)) => Some(system.wrapping_sub(offset)),
            _ => None,
        };
        let mut inputs = Vec::with_capacity(self.order.len());
        let mut in_op = Vec::with_capacity(self.order.len());
        for &at in &self.order {
            let device = self.group.subdevice(md, at).map_err(|e| describe(&e))?;
            let raw = device.inputs_raw();
            inputs.push(Inputs::unpack(&raw[..raw.len().min(INPUT_BYTES)]).unwrap_or_default());
            in_op.push(
                response
                    .subdevice_states
                    .get(at)
                    .is_some_and(|s| *s == ethercrab::SubDeviceState::Op),
            );
        }
        Ok(Exchanged { wkc: response.working_counter, inputs, in_op, reference_time_ns })
    }

    /// Asks an axis's SubDevice back to OP, its AL error acknowledged (after its sync manager
    /// watchdog dropped it to SAFE-OP); the exchanges show when it is there.
    pub fn request_op(&mut self, axis: usize) -> Result<(), String> {
        let md = &self.main.maindevice;
        let at = *self.order.get(axis).ok_or_else(|| format!("no axis {axis}"))?;
        let device = self.group.subdevice(md, at).map_err(|e| describe(&e))?;
        block(device.register_write(AL_CONTROL_REGISTER, AL_OP_ACK))
            .map(|_| ())
            .map_err(|e| describe(&e))
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::net::UnixDatagram;
    use std::sync::atomic::{AtomicBool, Ordering};

    use ethercrab::Command;

    use super::*;

    /// A wire to a SubDevice that answers every frame unchanged (as a segment that reads
    /// nothing does), whose next send can be held up as a stalled host holds up a thread.
    struct Pipe {
        near: UnixDatagram,
        hold_next_send: Arc<AtomicBool>,
    }

    /// How long a held-up send takes.
    const HELD_UP: Duration = Duration::from_millis(30);

    impl Wire for Pipe {
        fn send(&self, frame: &[u8]) -> std::io::Result<()> {
            if self.hold_next_send.swap(false, Ordering::SeqCst) {
                std::thread::sleep(HELD_UP);
            }
            self.near.send(frame).map(|_| ())
        }

        fn receive(&self, buffer: &mut [u8]) -> std::io::Result<Option<usize>> {
            match self.near.recv(buffer) {
                Ok(len) => Ok(Some(len)),
                Err(error) if error.kind() == std::io::ErrorKind::WouldBlock => Ok(None),
                Err(error) => Err(error),
            }
        }

        fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
            use std::os::fd::AsFd;
            self.near.as_fd()
        }
    }

    /// The far end: every frame back, its source address marked as a SubDevice marks it.
    fn answer(far: UnixDatagram) {
        let mut frame = [0u8; 2048];
        while let Ok(len) = far.recv(&mut frame) {
            frame[6] |= 0x02;
            if far.send(&frame[..len]).is_err() {
                return;
            }
        }
    }

    #[test]
    fn a_frame_given_up_while_it_is_being_sent_costs_no_later_frame() {
        let (near, far) = UnixDatagram::pair().expect("a socket pair");
        near.set_nonblocking(true).expect("non-blocking");
        std::thread::spawn(move || answer(far));
        let hold_next_send = Arc::new(AtomicBool::new(false));
        let wire = Pipe { near, hold_next_send: Arc::clone(&hold_next_send) };
        let timeouts = Timeouts {
            pdu: Duration::from_millis(200),
            wait_loop_delay: Duration::from_millis(1),
            ..Timeouts::default()
        };
        let main = Main::over(wire, timeouts, MainDeviceConfig::default()).expect("a MainDevice");
        let read = || Command::brd(0x0000).ignore_wkc().receive::<u16>(&main.maindevice);
        let in_time = |ms| Instant::now() + Duration::from_millis(ms);
        assert!(main.within(in_time(100), read()).is_some_and(|r| r.is_ok()), "a first read");

        // Given up after 2 ms while its send is held up for 30.
        hold_next_send.store(true, Ordering::SeqCst);
        assert!(main.within(in_time(2), read()).is_none(), "the held-up read given up");

        // Past the next time every PDU index comes round (one per read), each read comes back.
        for n in 0..600 {
            let read = main.within(in_time(100), read());
            assert!(read.as_ref().is_some_and(|r| r.is_ok()), "read {n} after it: {read:?}");
        }
    }
}
