//! One emulated EtherCAT SubDevice Controller (ESC): its registers and process memory, the
//! AL state machine, the SII EEPROM interface, sync managers (mailboxes and buffered process
//! data), FMMUs, the sync manager watchdog and the distributed-clock registers. The drive
//! application behind it ([`Drive`]) is passed in by the segment.

use super::coe::Mailbox;
use super::drive::Drive;
use super::sii::Layout;
use crate::al::{AlState, AlStatusCode};

/// Register addresses (ETG.1000.4 / the ESC datasheets' register map).
pub mod reg {
    pub const TYPE: u16 = 0x0000;
    pub const REVISION: u16 = 0x0001;
    pub const BUILD: u16 = 0x0002;
    pub const FMMU_COUNT: u16 = 0x0004;
    pub const SM_COUNT: u16 = 0x0005;
    pub const RAM_SIZE: u16 = 0x0006;
    pub const PORT_DESCRIPTOR: u16 = 0x0007;
    pub const FEATURES: u16 = 0x0008;
    pub const STATION_ADDRESS: u16 = 0x0010;
    pub const STATION_ALIAS: u16 = 0x0012;
    pub const DL_STATUS: u16 = 0x0110;
    pub const AL_CONTROL: u16 = 0x0120;
    pub const AL_STATUS: u16 = 0x0130;
    pub const AL_STATUS_CODE: u16 = 0x0134;
    pub const WATCHDOG_DIVIDER: u16 = 0x0400;
    pub const WATCHDOG_PDI: u16 = 0x0410;
    pub const WATCHDOG_SM: u16 = 0x0420;
    pub const WATCHDOG_STATUS: u16 = 0x0440;
    pub const SII_CONFIG: u16 = 0x0500;
    pub const SII_CONTROL: u16 = 0x0502;
    pub const SII_ADDRESS: u16 = 0x0504;
    pub const SII_DATA: u16 = 0x0508;
    pub const FMMU: u16 = 0x0600;
    pub const SM: u16 = 0x0800;
    pub const DC_RECEIVE_TIME: u16 = 0x0900;
    pub const DC_SYSTEM_TIME: u16 = 0x0910;
    pub const DC_RECEIVE_TIME_ECAT: u16 = 0x0918;
    pub const DC_SYSTEM_TIME_OFFSET: u16 = 0x0920;
    pub const DC_SYSTEM_TIME_DELAY: u16 = 0x0928;
    pub const DC_SYSTEM_TIME_DIFFERENCE: u16 = 0x092C;
}

/// The ESC's memory: registers (0x0000..0x1000) and 8 KiB of process RAM.
const MEMORY: usize = 0x3000;
/// FMMUs and sync managers the ESC has.
const FMMUS: usize = 8;
const SYNC_MANAGERS: usize = 8;

/// Register ranges the MainDevice cannot write (information, status, and the parts of the
/// sync manager channels the PDI owns).
fn read_only(addr: u16) -> bool {
    let sm = (addr >= reg::SM && addr < reg::SM + 8 * SYNC_MANAGERS as u16)
        .then(|| (addr - reg::SM) % 8);
    matches!(addr, 0x0000..=0x000F | 0x0110..=0x0111 | 0x0130..=0x0135 | 0x0440..=0x0441)
        || matches!(addr, 0x0900..=0x090F | 0x0918..=0x091F | 0x092C..=0x092F)
        || matches!(sm, Some(5) | Some(7))
}

/// One sync manager channel as the MainDevice configured it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SyncManager {
    start: u16,
    len: u16,
    control: u8,
    enabled: bool,
}

impl SyncManager {
    fn mailbox(self) -> bool {
        self.control & 0x03 == 0x02
    }

    /// Written by the MainDevice (else read by it).
    fn ecat_writes(self) -> bool {
        (self.control >> 2) & 0x03 == 0x01
    }

    fn watchdog(self) -> bool {
        self.control & 0x40 != 0
    }

    fn overlaps(self, addr: u16, len: usize) -> bool {
        self.enabled
            && self.len > 0
            && usize::from(addr) < usize::from(self.start) + usize::from(self.len)
            && usize::from(self.start) < usize::from(addr) + len
    }

    fn covers_last_byte(self, addr: u16, len: usize) -> bool {
        let last = usize::from(self.start) + usize::from(self.len) - 1;
        usize::from(addr) <= last && last < usize::from(addr) + len
    }
}

/// One emulated ESC.
#[derive(Debug, Clone)]
pub struct Esc {
    mem: Vec<u8>,
    sii: Vec<u8>,
    layout: Layout,
    mailbox: Mailbox,
    /// Replies waiting for the read mailbox, oldest first.
    replies: std::collections::VecDeque<Vec<u8>>,
    /// The reply in the read mailbox, and whether the MainDevice has yet to read it.
    in_mailbox: Option<Vec<u8>>,
    read_mailbox_full: bool,
    al: AlState,
    al_error: bool,
    dc: bool,
    /// This ESC's local clock: host time plus this offset, ns (ESCs power up at different
    /// times).
    clock_offset_ns: u64,
    /// What the drift compensation has added to the local clock, ns.
    drift_ns: i64,
    /// When the outputs' sync manager last took a complete buffer.
    last_outputs_ns: Option<u64>,
    /// New outputs since the drive last took them.
    pub(super) outputs_new: bool,
}

/// The most the time control loop moves a local clock at one system-time write, ns (about
/// 0.01 % of a 1 ms cycle, as an ESC's loop slews).
const MAX_SLEW_NS: i64 = 100;

impl Esc {
    /// An ESC at power-on: INIT, station address 0, its alias loaded from the SII.
    pub fn new(sii: Vec<u8>, layout: Layout, alias: u16, dc: bool, clock_offset_ns: u64) -> Self {
        let mut esc = Self {
            mem: vec![0; MEMORY],
            sii,
            layout,
            mailbox: Mailbox::default(),
            replies: Default::default(),
            in_mailbox: None,
            read_mailbox_full: false,
            al: AlState::Init,
            al_error: false,
            dc,
            clock_offset_ns,
            drift_ns: 0,
            last_outputs_ns: None,
            outputs_new: false,
        };
        esc.mem[usize::from(reg::TYPE)] = 0x11;
        esc.mem[usize::from(reg::REVISION)] = 0x01;
        esc.put_u16(reg::BUILD, 0x0001);
        esc.mem[usize::from(reg::FMMU_COUNT)] = FMMUS as u8;
        esc.mem[usize::from(reg::SM_COUNT)] = SYNC_MANAGERS as u8;
        esc.mem[usize::from(reg::RAM_SIZE)] = ((MEMORY - 0x1000) / 1024) as u8;
        // Ports 0 and 1: MII; ports 2 and 3: not implemented.
        esc.mem[usize::from(reg::PORT_DESCRIPTOR)] = 0x0F;
        // Byte-oriented FMMUs; distributed clocks (64 bit) when offered.
        let features: u16 = 0x0001 | if dc { 0x0004 | 0x0008 } else { 0 };
        esc.put_u16(reg::FEATURES, features);
        esc.put_u16(reg::STATION_ALIAS, alias);
        esc.put_u16(reg::WATCHDOG_DIVIDER, 2498);
        esc.put_u16(reg::WATCHDOG_PDI, 1000);
        esc.put_u16(reg::WATCHDOG_SM, 1000);
        esc.put_u16(reg::SII_CONTROL, 0x0040);
        esc.mem[usize::from(reg::AL_STATUS)] = AlState::Init as u8;
        esc
    }

    /// Sets the DL status for this ESC's place on the line: port 0 towards the MainDevice,
    /// port 1 on to the next ESC unless this one is the last.
    pub fn set_line_position(&mut self, last: bool) {
        // PDI operational; port 0 link and communication; port 1 the same unless last (then
        // its loop is closed); ports 2, 3 closed.
        let mut status: u16 = 0x0001 | 0x0010 | 0x0200;
        status |= if last { 0x0400 } else { 0x0020 | 0x0800 };
        status |= 0x1000 | 0x4000;
        self.put_u16(reg::DL_STATUS, status);
    }

    /// The AL state.
    pub fn al_state(&self) -> AlState {
        self.al
    }

    /// The AL status code (0: none).
    pub fn al_status_code(&self) -> AlStatusCode {
        AlStatusCode(self.u16_at(reg::AL_STATUS_CODE))
    }

    /// The configured station address.
    pub fn station_address(&self) -> u16 {
        self.u16_at(reg::STATION_ADDRESS)
    }

    fn u16_at(&self, addr: u16) -> u16 {
        let a = usize::from(addr);
        u16::from_le_bytes([self.mem[a], self.mem[a + 1]])
    }

    fn u32_at(&self, addr: u16) -> u32 {
        let a = usize::from(addr);
        u32::from_le_bytes([self.mem[a], self.mem[a + 1], self.mem[a + 2], self.mem[a + 3]])
    }

    fn u64_at(&self, addr: u16) -> u64 {
        u64::from(self.u32_at(addr)) | (u64::from(self.u32_at(addr + 4)) << 32)
    }

    fn put_u16(&mut self, addr: u16, value: u16) {
        let a = usize::from(addr);
        self.mem[a..a + 2].copy_from_slice(&value.to_le_bytes());
    }

    fn put_u32(&mut self, addr: u16, value: u32) {
        let a = usize::from(addr);
        self.mem[a..a + 4].copy_from_slice(&value.to_le_bytes());
    }

    fn put_u64(&mut self, addr: u16, value: u64) {
        let a = usize::from(addr);
        self.mem[a..a + 8].copy_from_slice(&value.to_le_bytes());
    }

    fn sync_manager(&self, i: usize) -> SyncManager {
        let base = reg::SM + 8 * i as u16;
        SyncManager {
            start: self.u16_at(base),
            len: self.u16_at(base + 2),
            control: self.mem[usize::from(base + 4)],
            enabled: self.mem[usize::from(base + 6)] & 0x01 != 0,
        }
    }

    /// The local clock, ns.
    fn local_time(&self, now_ns: u64) -> u64 {
        now_ns.wrapping_add(self.clock_offset_ns).wrapping_add_signed(self.drift_ns)
    }

    /// The system time: the local clock plus the offset the MainDevice set.
    fn system_time(&self, now_ns: u64) -> u64 {
        self.local_time(now_ns).wrapping_add(self.u64_at(reg::DC_SYSTEM_TIME_OFFSET))
    }

    /// Whether an access to process data is allowed now (SAFE-OP and OP).
    fn process_data_open(&self) -> bool {
        self.al >= AlState::SafeOp && self.al != AlState::Boot
    }

    /// A physical read of `len` bytes at `addr` by the MainDevice: the bytes, or `None` when
    /// the ESC refuses it (an empty read mailbox, process data before SAFE-OP), which leaves
    /// the working counter as it was.
    pub fn read(&mut self, drive: &Drive, addr: u16, len: usize, now_ns: u64) -> Option<Vec<u8>> {
        for i in 0..SYNC_MANAGERS {
            let sm = self.sync_manager(i);
            if !sm.overlaps(addr, len) {
                continue;
            }
            if sm.ecat_writes() {
                // The MainDevice's own buffers are not read back through the channel.
                return None;
            }
            if sm.mailbox() {
                if !self.read_mailbox_full {
                    return None;
                }
            } else {
                if !self.process_data_open() {
                    return None;
                }
                let start = usize::from(sm.start);
                let n = usize::from(sm.len).min(MEMORY - start);
                drive.read_inputs(&mut self.mem[start..start + n]);
            }
        }
        if self.dc {
            let system = self.system_time(now_ns);
            self.put_u64(reg::DC_SYSTEM_TIME, system);
        }
        let mut out = vec![0u8; len];
        let start = usize::from(addr);
        if start < MEMORY {
            let n = len.min(MEMORY - start);
            out[..n].copy_from_slice(&self.mem[start..start + n]);
        }
        // A read to the read mailbox's last byte empties it; the next reply moves in.
        let read_box = self.sync_manager(1);
        if read_box.mailbox()
            && read_box.overlaps(addr, len)
            && read_box.covers_last_byte(addr, len)
        {
            self.read_mailbox_full = false;
            self.sync_status();
            self.load_reply();
        }
        Some(out)
    }

    /// A physical write of `data` at `addr` by the MainDevice: false when the ESC refuses it
    /// (a full write mailbox, process data before SAFE-OP, the read channels).
    pub fn write(&mut self, drive: &mut Drive, addr: u16, data: &[u8], now_ns: u64) -> bool {
        let mut completes = Vec::new();
        for i in 0..SYNC_MANAGERS {
            let sm = self.sync_manager(i);
            if !sm.overlaps(addr, data.len()) {
                continue;
            }
            if !sm.ecat_writes() || (!sm.mailbox() && !self.process_data_open()) {
                return false;
            }
            if sm.covers_last_byte(addr, data.len()) {
                completes.push((i, sm));
            }
        }
        let start = usize::from(addr);
        let end = (start + data.len()).min(0x1000);
        let registers_before: Vec<u8> = self.mem[start.min(end)..end].to_vec();
        if start < MEMORY {
            let n = data.len().min(MEMORY - start);
            self.mem[start..start + n].copy_from_slice(&data[..n]);
        }
        // What the MainDevice may not write is put back.
        for (k, a) in (start..end).enumerate() {
            if read_only(a as u16) {
                self.mem[a] = registers_before[k];
            }
        }
        let touches = |register: u16, len: usize| {
            usize::from(register) < start + data.len() && start < usize::from(register) + len
        };
        for (_, sm) in completes {
            let s = usize::from(sm.start);
            let buffer = self.mem[s..s + usize::from(sm.len)].to_vec();
            if sm.mailbox() {
                if let Some(reply) = self.mailbox.answer(&buffer, drive) {
                    self.replies.push_back(reply);
                    if !self.read_mailbox_full {
                        self.load_reply();
                    }
                }
            } else {
                drive.write_outputs(&buffer);
                self.last_outputs_ns = Some(now_ns);
                self.outputs_new = true;
                let status = self.u16_at(reg::WATCHDOG_STATUS) | 0x0001;
                self.put_u16(reg::WATCHDOG_STATUS, status);
            }
        }
        if touches(reg::AL_CONTROL, 2) {
            let request = self.mem[usize::from(reg::AL_CONTROL)];
            self.al_request(drive, request);
        }
        if touches(reg::SII_CONTROL, 2) {
            self.sii_command();
        }
        for i in 0..SYNC_MANAGERS {
            let activate = reg::SM + 8 * i as u16 + 6;
            if touches(activate, 1) {
                self.sync_manager_activated(i);
            }
        }
        if self.dc {
            if touches(reg::DC_RECEIVE_TIME, 4) {
                // The segment latches the ports' receive times (it knows the line).
                self.mem[usize::from(reg::DC_RECEIVE_TIME)] = 0x01;
            }
            if touches(reg::DC_SYSTEM_TIME, 8) {
                self.compensate_drift(start, data, now_ns);
            }
        }
        true
    }

    /// Latches the receive times of a frame that reached port 0 at `port0_ns` and came
    /// back through port 1 at `port1_ns` (host time), after a write to 0x0900.
    pub fn latch_receive_times(&mut self, port0_ns: u64, port1_ns: Option<u64>) {
        if !self.dc || self.mem[usize::from(reg::DC_RECEIVE_TIME)] != 0x01 {
            return;
        }
        let t0 = self.local_time(port0_ns);
        self.put_u32(reg::DC_RECEIVE_TIME, t0 as u32);
        self.put_u32(reg::DC_RECEIVE_TIME + 4, port1_ns.map_or(0, |t| self.local_time(t) as u32));
        self.put_u32(reg::DC_RECEIVE_TIME + 8, 0);
        self.put_u32(reg::DC_RECEIVE_TIME + 12, 0);
        self.put_u64(reg::DC_RECEIVE_TIME_ECAT, t0);
    }

    /// A write of the system time (the reference clock's, distributed by ARMW/FRMW): the
    /// difference to this ESC's own, in 0x092C, and a step of the drift compensation.
    fn compensate_drift(&mut self, start: usize, data: &[u8], now_ns: u64) {
        let at = usize::from(reg::DC_SYSTEM_TIME);
        if start > at || start + data.len() < at + 4 {
            return;
        }
        let offset = at - start;
        let wide = start + data.len() >= at + 8;
        let received = if wide {
            u64::from_le_bytes(data[offset..offset + 8].try_into().unwrap_or([0; 8]))
        } else {
            u64::from(u32::from_le_bytes(data[offset..offset + 4].try_into().unwrap_or([0; 4])))
        };
        let delay = u64::from(self.u32_at(reg::DC_SYSTEM_TIME_DELAY));
        let own = self.system_time(now_ns);
        let diff = if wide {
            received.wrapping_add(delay).wrapping_sub(own) as i64
        } else {
            i64::from(received.wrapping_add(delay).wrapping_sub(own) as u32 as i32)
        };
        // The register holds the magnitude, bit 31 set when the local copy is smaller.
        let magnitude = diff.unsigned_abs().min(0x7FFF_FFFF) as u32;
        let register = if diff > 0 { magnitude | 0x8000_0000 } else { magnitude };
        self.put_u32(reg::DC_SYSTEM_TIME_DIFFERENCE, register);
        // The time control loop slews the clock, it does not jump: a sixteenth of the
        // difference, at most MAX_SLEW_NS a write (a MainDevice's blanking write of 0 at
        // start-up moves a clock by no more than that).
        self.drift_ns += (diff / 16).clamp(-MAX_SLEW_NS, MAX_SLEW_NS);
    }

    fn load_reply(&mut self) {
        let read_box = self.sync_manager(1);
        let Some(reply) = self.replies.pop_front() else { return };
        if !read_box.enabled || !read_box.mailbox() {
            return;
        }
        let start = usize::from(read_box.start);
        let len = usize::from(read_box.len).min(MEMORY - start);
        self.mem[start..start + len].fill(0);
        let n = reply.len().min(len);
        self.mem[start..start + n].copy_from_slice(&reply[..n]);
        self.in_mailbox = Some(reply);
        self.read_mailbox_full = true;
        self.sync_status();
    }

    /// The mailbox status bits of sync managers 0 and 1.
    fn sync_status(&mut self) {
        let status = usize::from(reg::SM + 8 + 5);
        if self.read_mailbox_full {
            self.mem[status] |= 0x08;
        } else {
            self.mem[status] &= !0x08;
        }
        // The write mailbox is read by the application as soon as it is full.
        self.mem[usize::from(reg::SM + 5)] &= !0x08;
    }

    fn sync_manager_activated(&mut self, i: usize) {
        let sm = self.sync_manager(i);
        let base = usize::from(reg::SM) + 8 * i;
        if !sm.enabled {
            if i == 1 {
                self.read_mailbox_full = false;
                self.replies.clear();
                self.in_mailbox = None;
            }
            self.sync_status();
            return;
        }
        // The read mailbox's repeat: the MainDevice toggles the request bit, the ESC puts
        // the last reply back and toggles the acknowledge bit to match.
        if i == 1 && sm.mailbox() {
            let request = self.mem[base + 6] & 0x02;
            let acked = self.mem[base + 7] & 0x02;
            if request != acked {
                if let Some(reply) = self.in_mailbox.take() {
                    self.replies.push_front(reply);
                    self.read_mailbox_full = false;
                    self.load_reply();
                }
                self.mem[base + 7] = (self.mem[base + 7] & !0x02) | request;
            }
        }
        self.sync_status();
    }

    /// The SII interface: a read puts 8 bytes at the word address into the data register, a
    /// write (write-enabled) stores one word, a reload loads the alias again.
    fn sii_command(&mut self) {
        let control = self.u16_at(reg::SII_CONTROL);
        // The PDI owns the EEPROM (0x0500 bit 0) unless the MainDevice forces access.
        let config = self.mem[usize::from(reg::SII_CONFIG)];
        let ecat_owns = config & 0x01 == 0 || config & 0x02 != 0;
        let command = (control >> 8) & 0x07;
        let address = self.u32_at(reg::SII_ADDRESS) as usize;
        let mut status: u16 = 0x0040;
        if ecat_owns {
            match command {
                0x01 => {
                    for k in 0..8 {
                        let byte = self.sii.get(address * 2 + k).copied().unwrap_or(0xFF);
                        self.mem[usize::from(reg::SII_DATA) + k] = byte;
                    }
                }
                0x02 if control & 0x0001 != 0 => {
                    let at = address * 2;
                    if self.sii.len() < at + 2 {
                        self.sii.resize(at + 2, 0xFF);
                    }
                    let data = usize::from(reg::SII_DATA);
                    self.sii[at..at + 2].copy_from_slice(&self.mem[data..data + 2]);
                }
                // Write without write enable: write error.
                0x02 => status |= 0x4000,
                0x04 => {
                    let alias = u16::from_le_bytes([self.sii[8], self.sii[9]]);
                    self.put_u16(reg::STATION_ALIAS, alias);
                }
                _ => {}
            }
        }
        self.put_u16(reg::SII_CONTROL, status);
    }

    /// A request written to AL control.
    fn al_request(&mut self, drive: &mut Drive, request: u8) {
        let ack = request & 0x10 != 0;
        let current = self.al;
        let Some(to) = AlState::from_code(request) else {
            self.al_fail(AlStatusCode::UNKNOWN_STATE);
            return;
        };
        // An error not acknowledged holds the ESC where it is, but for a lower state.
        if self.al_error && !ack && to.rank() > current.rank() {
            return;
        }
        if ack {
            self.al_error = false;
            self.put_u16(reg::AL_STATUS_CODE, 0);
        }
        if to == current {
            self.publish_al();
            return;
        }
        use AlState::*;
        let result = match (current, to) {
            (_, Boot) => Err(AlStatusCode::BOOTSTRAP_NOT_SUPPORTED),
            (_, Init) => {
                self.sync_manager_reset();
                Ok(())
            }
            (Init, PreOp) => self.check_mailboxes(),
            (PreOp | SafeOp | Op, PreOp) | (SafeOp | Op, SafeOp) => Ok(()),
            (PreOp, SafeOp) => {
                let lengths = (self.process_data_len(2), self.process_data_len(3));
                drive.al_changed(SafeOp, lengths)
            }
            (SafeOp, Op) => Ok(()),
            _ => Err(AlStatusCode::INVALID_STATE_CHANGE),
        };
        match result {
            Ok(()) => {
                self.al = to;
                if to >= SafeOp {
                    self.last_outputs_ns = None;
                }
                let lengths = (self.process_data_len(2), self.process_data_len(3));
                // The drive was asked above for PRE-OP → SAFE-OP; now it learns the state.
                let _ = drive.al_changed(to, lengths);
                self.publish_al();
            }
            Err(code) => self.al_fail(code),
        }
    }

    fn process_data_len(&self, i: usize) -> usize {
        let sm = self.sync_manager(i);
        if sm.enabled { usize::from(sm.len) } else { 0 }
    }

    fn check_mailboxes(&self) -> Result<(), AlStatusCode> {
        let (write, read) = (self.sync_manager(0), self.sync_manager(1));
        let ok = write.enabled
            && read.enabled
            && write.mailbox()
            && read.mailbox()
            && write.ecat_writes()
            && !read.ecat_writes()
            && (write.start, write.len) == self.layout.mailbox_out
            && (read.start, read.len) == self.layout.mailbox_in;
        if ok { Ok(()) } else { Err(AlStatusCode::INVALID_MAILBOX_CONFIGURATION) }
    }

    fn sync_manager_reset(&mut self) {
        self.read_mailbox_full = false;
        self.replies.clear();
        self.in_mailbox = None;
        self.sync_status();
    }

    fn al_fail(&mut self, code: AlStatusCode) {
        self.al_error = true;
        self.put_u16(reg::AL_STATUS_CODE, code.0);
        self.publish_al();
    }

    fn publish_al(&mut self) {
        let error = if self.al_error { 0x10 } else { 0 };
        self.mem[usize::from(reg::AL_STATUS)] = self.al as u8 | error;
    }

    /// The sync manager watchdog: in OP, no complete output buffer for its time turns the
    /// outputs off (the drive loses its outputs) and drops the ESC to SAFE-OP with the error
    /// 0x001B. True when it ran out now.
    pub fn check_watchdog(&mut self, drive: &mut Drive, now_ns: u64) -> bool {
        let outputs = self.sync_manager(2);
        let multiplier = u64::from(self.u16_at(reg::WATCHDOG_SM));
        if self.al != AlState::Op || !outputs.enabled || !outputs.watchdog() || multiplier == 0 {
            return false;
        }
        let since = *self.last_outputs_ns.get_or_insert(now_ns);
        // One watchdog unit: (divider + 2) × 40 ns.
        let unit_ns = (u64::from(self.u16_at(reg::WATCHDOG_DIVIDER)) + 2) * 40;
        if now_ns.saturating_sub(since) <= multiplier * unit_ns {
            return false;
        }
        let status = self.u16_at(reg::WATCHDOG_STATUS) & !0x0001;
        self.put_u16(reg::WATCHDOG_STATUS, status);
        self.al = AlState::SafeOp;
        let lengths = (self.process_data_len(2), self.process_data_len(3));
        let _ = drive.al_changed(AlState::SafeOp, lengths);
        self.al_fail(AlStatusCode::SYNC_MANAGER_WATCHDOG);
        true
    }

    /// A logical access through the FMMUs: in the write phase the datagram's bytes go to the
    /// mapped memory, in the read phase the mapped memory comes into the datagram. True when
    /// an FMMU of that direction took part.
    pub fn logical(
        &mut self,
        drive: &mut Drive,
        address: u32,
        data: &mut [u8],
        write_phase: bool,
        now_ns: u64,
    ) -> bool {
        let mut done = false;
        for i in 0..FMMUS {
            let base = usize::from(reg::FMMU) + 16 * i;
            let f = &self.mem[base..base + 16];
            let logical = u32::from_le_bytes([f[0], f[1], f[2], f[3]]);
            let len = u16::from_le_bytes([f[4], f[5]]);
            let physical = u16::from_le_bytes([f[8], f[9]]);
            let (reads, writes, active) = (f[11] & 0x01 != 0, f[11] & 0x02 != 0, f[12] & 0x01 != 0);
            if !active || len == 0 || (write_phase && !writes) || (!write_phase && !reads) {
                continue;
            }
            let (lo, hi) = (u64::from(logical), u64::from(logical) + u64::from(len));
            let (dlo, dhi) = (u64::from(address), u64::from(address) + data.len() as u64);
            let (from, to) = (lo.max(dlo), hi.min(dhi));
            if from >= to {
                continue;
            }
            let phys = physical.wrapping_add((from - lo) as u16);
            let span = (from - dlo) as usize..(to - dlo) as usize;
            if write_phase {
                done |= self.write(drive, phys, &data[span], now_ns);
            } else if let Some(bytes) = self.read(drive, phys, span.len(), now_ns) {
                data[span].copy_from_slice(&bytes);
                done = true;
            }
        }
        done
    }
}
