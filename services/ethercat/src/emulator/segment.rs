//! An emulated EtherCAT segment: a line of drives, each behind its own ESC, through which a
//! MainDevice's frames pass in order, as on a real line (port 0 in, port 1 on to the next,
//! the last one closing the loop).

use super::drive::{Drive, DriveSpec, default_rx_pdo, default_tx_pdo};
use super::esc::Esc;
use super::sii::{self, Layout, SiiContents};
use crate::al::{AlState, AlStatusCode};
use crate::frame::{self, Cmd, FrameError};

/// Forward delay of the frame through one ESC and its cable, ns (a typical 100BASE-TX
/// ESC forwards in about 500 ns, plus 5 ns per metre of cable).
pub const HOP_NS: u64 = 600;

/// What a frame did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Processed {
    /// Datagrams in the frame.
    pub datagrams: usize,
    /// Whether it was a process-data exchange: new outputs reached the drives.
    pub exchange: bool,
}

/// The line of emulated drives.
#[derive(Debug)]
pub struct Segment {
    escs: Vec<Esc>,
    drives: Vec<Drive>,
}

impl Segment {
    /// A line of `specs.len()` drives at power-on; `dc` offers distributed clocks.
    pub fn new(specs: Vec<DriveSpec>, dc: bool) -> Self {
        let n = specs.len();
        let mut escs = Vec::with_capacity(n);
        let mut drives = Vec::with_capacity(n);
        for (i, spec) in specs.into_iter().enumerate() {
            let layout = Layout::default();
            let contents = SiiContents {
                identity: spec.identity,
                alias: spec.alias,
                name: spec.name.clone(),
                layout,
                rx: default_rx_pdo(),
                tx: default_tx_pdo(),
            };
            // Each ESC's clock starts at its own time (a few ms apart, as at power-on); the
            // first, the reference clock, with the segment's own time (cell time, for a
            // simulator in lockstep), so that its local time is the time of every exchange.
            let clock_offset = i as u64 * 3_217_000;
            let mut esc = Esc::new(sii::image(&contents), layout, spec.alias, dc, clock_offset);
            esc.set_line_position(i + 1 == n);
            escs.push(esc);
            drives.push(Drive::new(spec));
        }
        Self { escs, drives }
    }

    /// The drives, in line order.
    pub fn drives(&self) -> &[Drive] {
        &self.drives
    }

    /// The drives, for the plant to read their torques and give them their joints' motion.
    pub fn drives_mut(&mut self) -> &mut [Drive] {
        &mut self.drives
    }

    /// The AL state and status code of each SubDevice.
    pub fn al_states(&self) -> Vec<(AlState, AlStatusCode)> {
        self.escs.iter().map(|e| (e.al_state(), e.al_status_code())).collect()
    }

    /// Passes one frame (from its Ethernet header on) through the line, in place. `step` is
    /// called once for each datagram that brought new outputs, after the drives took them
    /// and before the inputs are read back: the plant's tick in lockstep, so that the
    /// exchange returns the state its own command led to.
    pub fn process(
        &mut self,
        frame: &mut [u8],
        now_ns: u64,
        step: &mut dyn FnMut(&mut [Drive]),
    ) -> Result<Processed, FrameError> {
        let mut processed = Processed::default();
        {
            let datagrams = frame::datagrams(frame)?;
            processed.datagrams = datagrams.len();
            for mut datagram in datagrams {
                let Some(cmd) = datagram.cmd() else { continue };
                let added = match cmd {
                    Cmd::Nop => 0,
                    Cmd::Lrd | Cmd::Lwr | Cmd::Lrw => {
                        let (added, exchanged) = self.logical(cmd, &mut datagram, now_ns, step);
                        processed.exchange |= exchanged;
                        added
                    }
                    _ => self.physical(cmd, &mut datagram, now_ns),
                };
                datagram.set_wkc(datagram.wkc().wrapping_add(added));
            }
        }
        // The first ESC marks the frame on its way back (the source address's U/L bit).
        if let Some(byte) = frame.get_mut(6) {
            *byte |= 0x02;
        }
        Ok(processed)
    }

    /// Waits (at most `timeout`) for one frame on `link`, passes it through the line at host
    /// time `now_ns()` and sends it back: what it did, or `None` when no frame came. A frame
    /// that is not a well-formed EtherCAT frame is dropped, as an ESC drops it, and counted
    /// in `dropped`.
    pub fn answer(
        &mut self,
        link: &crate::link::RawLink,
        buffer: &mut [u8],
        timeout: std::time::Duration,
        now_ns: &dyn Fn() -> u64,
        dropped: &mut u64,
        step: &mut dyn FnMut(&mut [Drive]),
    ) -> std::io::Result<Option<Processed>> {
        let Some(len) = link.receive(buffer, timeout)? else { return Ok(None) };
        let frame = &mut buffer[..len];
        match self.process(frame, now_ns(), step) {
            Ok(processed) => {
                link.send(frame)?;
                Ok(Some(processed))
            }
            Err(error) => {
                *dropped += 1;
                tracing::debug!(%error, "frame dropped");
                Ok(None)
            }
        }
    }

    /// Checks every ESC's sync manager watchdog and lets drives act on faults raised between
    /// exchanges; the axes whose watchdog ran out now.
    pub fn poll(&mut self, now_ns: u64) -> Vec<usize> {
        let mut expired = Vec::new();
        for (i, (esc, drive)) in self.escs.iter_mut().zip(&mut self.drives).enumerate() {
            if esc.check_watchdog(drive, now_ns) {
                expired.push(i);
            }
        }
        expired
    }

    fn physical(&mut self, cmd: Cmd, datagram: &mut frame::Datagram<'_>, now_ns: u64) -> u16 {
        let ado = datagram.ado();
        let mut adp = datagram.adp();
        let counts_position = matches!(
            cmd,
            Cmd::Aprd | Cmd::Apwr | Cmd::Aprw | Cmd::Armw | Cmd::Brd | Cmd::Bwr | Cmd::Brw
        );
        let mut added = 0u16;
        let n = self.escs.len();
        let latch = matches!(cmd, Cmd::Bwr | Cmd::Apwr | Cmd::Fpwr)
            && usize::from(ado) <= usize::from(super::esc::reg::DC_RECEIVE_TIME)
            && usize::from(super::esc::reg::DC_RECEIVE_TIME)
                < usize::from(ado) + datagram.data.len();
        // ARMW/FRMW: the one addressed reads; what it read is written by all the others.
        let mut read_by_addressed = false;
        for (i, (esc, drive)) in self.escs.iter_mut().zip(&mut self.drives).enumerate() {
            let addressed = match cmd {
                Cmd::Aprd | Cmd::Apwr | Cmd::Aprw | Cmd::Armw => adp == 0,
                Cmd::Fprd | Cmd::Fpwr | Cmd::Fprw | Cmd::Frmw => esc.station_address() == adp,
                _ => true,
            };
            let len = datagram.data.len();
            match cmd {
                Cmd::Armw | Cmd::Frmw => {
                    if addressed {
                        if let Some(bytes) = esc.read(drive, ado, len, now_ns) {
                            datagram.data.copy_from_slice(&bytes);
                            added += 1;
                            read_by_addressed = true;
                        }
                    } else if read_by_addressed && esc.write(drive, ado, datagram.data, now_ns) {
                        added += 1;
                    }
                }
                Cmd::Brd | Cmd::Brw => {
                    let incoming = datagram.data.to_vec();
                    if let Some(bytes) = esc.read(drive, ado, len, now_ns) {
                        for (d, b) in datagram.data.iter_mut().zip(bytes) {
                            *d |= b;
                        }
                        added += 1;
                    }
                    if cmd == Cmd::Brw && esc.write(drive, ado, &incoming, now_ns) {
                        added += 2;
                    }
                }
                _ if !addressed => {}
                _ => {
                    let incoming = datagram.data.to_vec();
                    if cmd.reads()
                        && let Some(bytes) = esc.read(drive, ado, len, now_ns)
                    {
                        datagram.data.copy_from_slice(&bytes);
                        added += 1;
                    }
                    if cmd.writes() && esc.write(drive, ado, &incoming, now_ns) {
                        added += if cmd.reads() { 2 } else { 1 };
                    }
                }
            }
            if latch {
                let last = i + 1 == n;
                let port0 = now_ns + i as u64 * HOP_NS;
                let port1 = (!last).then(|| now_ns + (2 * (n - 1) - i) as u64 * HOP_NS);
                esc.latch_receive_times(port0, port1);
            }
            // Every ESC counts the position up as the datagram passes, addressed or not.
            if counts_position {
                adp = adp.wrapping_add(1);
            }
        }
        if counts_position {
            datagram.set_adp(adp);
        }
        added
    }

    fn logical(
        &mut self,
        cmd: Cmd,
        datagram: &mut frame::Datagram<'_>,
        now_ns: u64,
        step: &mut dyn FnMut(&mut [Drive]),
    ) -> (u16, bool) {
        let address = datagram.logical();
        let mut counts = vec![0u16; self.escs.len()];
        if cmd.writes() {
            let weight = if cmd.reads() { 2 } else { 1 };
            for (k, (esc, drive)) in self.escs.iter_mut().zip(&mut self.drives).enumerate() {
                if esc.logical(drive, address, datagram.data, true, now_ns) {
                    counts[k] += weight;
                }
            }
        }
        let mut exchanged = false;
        for (esc, drive) in self.escs.iter_mut().zip(&mut self.drives) {
            if std::mem::take(&mut esc.outputs_new) {
                drive.cycle();
                exchanged = true;
            }
        }
        if exchanged {
            step(&mut self.drives);
        }
        if cmd.reads() {
            for (k, (esc, drive)) in self.escs.iter_mut().zip(&mut self.drives).enumerate() {
                if esc.logical(drive, address, datagram.data, false, now_ns) {
                    counts[k] += 1;
                }
            }
        }
        (counts.iter().sum(), exchanged)
    }
}

#[cfg(test)]
mod tests {
    use super::super::coe::{sdo_reply, sdo_request};
    use super::super::esc::reg;
    use super::super::sii::Identity;
    use super::*;
    use crate::cia402::{AxisScale, Command, DriveState, MODE_CST, error_code, index as obj};

    const MAC: [u8; 6] = [0x10; 6];

    fn specs(n: usize) -> Vec<DriveSpec> {
        (0..n)
            .map(|i| DriveSpec {
                identity: Identity {
                    vendor: 0x0AB5,
                    product: 0x5343_0402,
                    revision: 1,
                    serial: i as u32,
                },
                alias: 0x100 + i as u16,
                name: format!("axis {i}"),
                scale: AxisScale {
                    counts_per_unit: 1e6,
                    rated_torque_nm: 1.0,
                    effort_per_motor_torque: 100.0,
                },
                max_torque_per_mille: 3000,
            })
            .collect()
    }

    /// A MainDevice's side, one datagram per frame.
    struct Main {
        segment: Segment,
        now: u64,
        steps: usize,
    }

    impl Main {
        fn new(n: usize) -> Self {
            Self { segment: Segment::new(specs(n), true), now: 0, steps: 0 }
        }

        fn send(&mut self, code: u8, address: u32, data: &[u8]) -> (Vec<u8>, u16) {
            self.now += 1_000_000;
            let mut frame = frame::build(MAC, &[(code, address, data)]);
            let steps = &mut self.steps;
            self.segment.process(&mut frame, self.now, &mut |_| *steps += 1).unwrap();
            assert_eq!(frame[6], 0x12, "marked on its way back");
            let d = frame::datagrams(&mut frame).unwrap();
            (d[0].data.to_vec(), d[0].wkc())
        }

        fn fp(station: u16, register: u16) -> u32 {
            u32::from(station) | (u32::from(register) << 16)
        }

        fn fprd(&mut self, station: u16, register: u16, len: usize) -> (Vec<u8>, u16) {
            self.send(4, Self::fp(station, register), &vec![0; len])
        }

        fn fpwr(&mut self, station: u16, register: u16, data: &[u8]) -> u16 {
            self.send(5, Self::fp(station, register), data).1
        }

        fn sii_read(&mut self, station: u16, word: u16) -> [u8; 8] {
            let mut request = vec![0x00, 0x01];
            request.extend_from_slice(&u32::from(word).to_le_bytes());
            assert_eq!(self.fpwr(station, reg::SII_CONTROL, &request), 1);
            let (status, _) = self.fprd(station, reg::SII_CONTROL, 2);
            assert_eq!(status[1] & 0x80, 0, "not busy");
            assert_eq!(status[0] & 0x40, 0x40, "8-byte reads");
            self.fprd(station, reg::SII_DATA, 8).0.try_into().unwrap()
        }

        fn al(&mut self, station: u16, state: AlState) -> (u8, u16) {
            self.fpwr(station, reg::AL_CONTROL, &[state as u8 | 0x10, 0]);
            let (status, _) = self.fprd(station, reg::AL_STATUS, 6);
            (status[0], u16::from_le_bytes([status[4], status[5]]))
        }

        fn sdo(
            &mut self,
            station: u16,
            index: u16,
            sub: u8,
            download: Option<&[u8]>,
        ) -> Result<Vec<u8>, u32> {
            let mut request = sdo_request(1, index, sub, download);
            request.resize(128, 0);
            assert_eq!(self.fpwr(station, 0x1000, &request), 1, "the write mailbox takes it");
            let (status, _) = self.fprd(station, reg::SM + 8 + 5, 1);
            assert_eq!(status[0] & 0x08, 0x08, "a reply waits");
            let (reply, wkc) = self.fprd(station, 0x1080, 128);
            assert_eq!(wkc, 1);
            let (_, again) = self.fprd(station, 0x1080, 128);
            assert_eq!(again, 0, "an empty read mailbox is not read");
            sdo_reply(&reply)
        }

        fn sm(&mut self, station: u16, i: u16, start: u16, len: u16, control: u8) {
            let mut config = start.to_le_bytes().to_vec();
            config.extend_from_slice(&len.to_le_bytes());
            config.extend_from_slice(&[control, 0xFF, 0x01, 0xFF]);
            assert_eq!(self.fpwr(station, reg::SM + 8 * i, &config), 1);
        }

        fn fmmu(&mut self, station: u16, i: u16, logical: u32, len: u16, physical: u16, kind: u8) {
            let mut config = logical.to_le_bytes().to_vec();
            config.extend_from_slice(&len.to_le_bytes());
            config.extend_from_slice(&[0, 7]);
            config.extend_from_slice(&physical.to_le_bytes());
            config.extend_from_slice(&[0, kind, 1, 0, 0, 0]);
            assert_eq!(self.fpwr(station, reg::FMMU + 16 * i, &config), 1);
        }

        /// Brings the line to OP as a MainDevice does: addresses, SII, mailboxes, PRE-OP,
        /// process data sync managers and FMMUs (outputs then inputs per drive), SAFE-OP, OP.
        fn bring_to_op(&mut self, n: usize) {
            assert_eq!(self.send(7, 0, &[0, 0]).1, n as u16, "BRD counts the drives");
            for i in 0..n {
                let position = 0u16.wrapping_sub(i as u16);
                let station = 0x1000 + i as u16;
                let data = station.to_le_bytes();
                assert_eq!(
                    self.send(
                        2,
                        u32::from(position) | (u32::from(reg::STATION_ADDRESS) << 16),
                        &data
                    )
                    .1,
                    1
                );
                self.sm(station, 0, 0x1000, 128, 0x26);
                self.sm(station, 1, 0x1080, 128, 0x22);
                assert_eq!(self.al(station, AlState::PreOp), (AlState::PreOp as u8, 0));
                self.sm(station, 2, 0x1100, 6, 0x64);
                self.sm(station, 3, 0x1180, 14, 0x20);
                let base = 20 * i as u32;
                self.fmmu(station, 0, base, 6, 0x1100, 0x02);
                self.fmmu(station, 1, base + 6, 14, 0x1180, 0x01);
                assert_eq!(self.al(station, AlState::SafeOp), (AlState::SafeOp as u8, 0));
                assert_eq!(self.al(station, AlState::Op), (AlState::Op as u8, 0));
            }
        }

        /// One LRW over every drive's outputs and inputs: the statuswords and positions.
        fn exchange(&mut self, n: usize, controlword: u16, torque: i16) -> (Vec<(u16, i32)>, u16) {
            let mut image = vec![0u8; 20 * n];
            for i in 0..n {
                image[20 * i..20 * i + 2].copy_from_slice(&controlword.to_le_bytes());
                image[20 * i + 2..20 * i + 4].copy_from_slice(&torque.to_le_bytes());
                image[20 * i + 4] = MODE_CST as u8;
            }
            let (back, wkc) = self.send(12, 0, &image);
            let inputs = (0..n)
                .map(|i| {
                    let at = 20 * i + 6;
                    (
                        u16::from_le_bytes([back[at], back[at + 1]]),
                        i32::from_le_bytes(back[at + 2..at + 6].try_into().unwrap()),
                    )
                })
                .collect();
            (inputs, wkc)
        }
    }

    #[test]
    fn a_maindevice_reads_the_identity_from_the_sii_and_configures_the_line_to_op() {
        let mut main = Main::new(4);
        // Before addresses are set: positional reads.
        let (dl, wkc) = main.send(
            1,
            u32::from(0u16.wrapping_sub(3)) | (u32::from(reg::DL_STATUS) << 16),
            &[0, 0],
        );
        assert_eq!(
            (wkc, u16::from_le_bytes([dl[0], dl[1]]) & 0x0F00),
            (1, 0x0600),
            "the last drive closes the loop"
        );
        main.bring_to_op(4);
        for i in 0..4u16 {
            let words = main.sii_read(0x1000 + i, 0x0008);
            assert_eq!(u32::from_le_bytes(words[0..4].try_into().unwrap()), 0x0AB5);
            assert_eq!(u32::from_le_bytes(words[4..8].try_into().unwrap()), 0x5343_0402);
            let (alias, _) = main.fprd(0x1000 + i, reg::STATION_ALIAS, 2);
            assert_eq!(u16::from_le_bytes([alias[0], alias[1]]), 0x100 + i);
        }
        assert!(main.segment.al_states().iter().all(|(s, c)| *s == AlState::Op && c.0 == 0));
    }

    #[test]
    fn sdo_transfers_go_through_the_mailboxes_and_mapping_is_refused_after_pre_op() {
        let mut main = Main::new(1);
        main.bring_to_op(1);
        assert_eq!(
            main.sdo(0x1000, obj::IDENTITY, 2, None),
            Ok(0x5343_0402u32.to_le_bytes().to_vec())
        );
        assert_eq!(main.sdo(0x1000, obj::DEVICE_NAME, 0, None), Ok(b"axis 0".to_vec()));
        assert_eq!(
            main.sdo(0x1000, obj::RXPDO_MAPPING, 0, Some(&[0])),
            Err(super::super::od::abort::DEVICE_STATE)
        );
        assert_eq!(
            main.sdo(0x1000, obj::SM2_ASSIGN, 1, None),
            Ok(0x1600u16.to_le_bytes().to_vec())
        );
    }

    #[test]
    fn a_state_change_out_of_order_or_with_a_wrong_mapping_is_refused_with_its_code() {
        let mut main = Main::new(1);
        main.fpwr(0, reg::STATION_ADDRESS, &[0, 0]);
        let (status, code) = main.al(0, AlState::Op);
        assert_eq!((status, code), (AlState::Init as u8 | 0x10, 0x0011));
        let (status, code) = main.al(0, AlState::PreOp);
        assert_eq!((status, code), (AlState::Init as u8 | 0x10, 0x0016), "no mailboxes");
        main.sm(0, 0, 0x1000, 128, 0x26);
        main.sm(0, 1, 0x1080, 128, 0x22);
        assert_eq!(main.al(0, AlState::PreOp), (AlState::PreOp as u8, 0));
        main.sm(0, 2, 0x1100, 4, 0x64);
        main.sm(0, 3, 0x1180, 14, 0x20);
        assert_eq!(main.al(0, AlState::SafeOp), (AlState::PreOp as u8 | 0x10, 0x001D));
    }

    #[test]
    fn each_exchange_steps_the_plant_once_and_returns_the_state_its_command_led_to() {
        let n = 4;
        let mut main = Main::new(n);
        main.bring_to_op(n);
        let (inputs, wkc) = main.exchange(n, 0, 0);
        assert_eq!(wkc, 3 * n as u16, "every drive read and written");
        assert!(inputs.iter().all(|(s, _)| DriveState::from_statusword(*s) == Some(DriveState::SwitchOnDisabled)));
        for command in [Command::Shutdown, Command::SwitchOn, Command::EnableOperation] {
            main.exchange(n, command.controlword(), 0);
        }
        // The plant: each joint moves by its effort (a stand-in for the dynamics).
        main.steps = 0;
        let mut frame = frame::build(
            MAC,
            &[(12, 0, &{
                let mut image = vec![0u8; 20 * n];
                for i in 0..n {
                    image[20 * i..20 * i + 2]
                        .copy_from_slice(&Command::EnableOperation.controlword().to_le_bytes());
                    image[20 * i + 2..20 * i + 4].copy_from_slice(&250i16.to_le_bytes());
                    image[20 * i + 4] = MODE_CST as u8;
                }
                image
            })],
        );
        let mut efforts = Vec::new();
        main.segment
            .process(&mut frame, 1, &mut |drives| {
                for drive in drives.iter_mut() {
                    let effort = drive.effort().unwrap_or(f64::NAN);
                    efforts.push(effort);
                    drive.set_feedback(effort * 1e-6, 0.0, effort);
                }
            })
            .unwrap();
        assert_eq!(efforts, vec![25.0; n], "250 ‰ of 1 N·m through 100 N per N·m");
        let d = frame::datagrams(&mut frame).unwrap();
        let at = 6;
        let status = u16::from_le_bytes([d[0].data[at], d[0].data[at + 1]]);
        let position = i32::from_le_bytes(d[0].data[at + 2..at + 6].try_into().unwrap());
        assert_eq!(DriveState::from_statusword(status), Some(DriveState::OperationEnabled));
        assert_eq!(position, 25, "the state after this exchange's own command");
    }

    #[test]
    fn no_outputs_for_the_watchdog_time_turn_torque_off_and_drop_to_safe_op() {
        let mut main = Main::new(2);
        main.bring_to_op(2);
        // A 10 ms watchdog: 100 units of 100 µs.
        for station in [0x1000, 0x1001] {
            main.fpwr(station, reg::WATCHDOG_SM, &100u16.to_le_bytes());
        }
        for command in [Command::Shutdown, Command::EnableOperation] {
            main.exchange(2, command.controlword(), 0);
        }
        assert!(main.segment.drives().iter().all(|d| d.state() == DriveState::OperationEnabled));
        let now = main.now;
        assert!(main.segment.poll(now + 9_000_000).is_empty(), "within its time");
        assert_eq!(main.segment.poll(now + 11_000_000), vec![0, 1]);
        for drive in main.segment.drives() {
            assert_eq!(
                (drive.state(), drive.error_code()),
                (DriveState::Fault, error_code::COMMUNICATION_LOST)
            );
            assert_eq!(drive.effort(), None);
        }
        assert!(
            main.segment.al_states().iter().all(|(s, c)| *s == AlState::SafeOp && c.0 == 0x001B)
        );
        let (watchdog, _) = main.fprd(0x1000, reg::WATCHDOG_STATUS, 2);
        assert_eq!(watchdog[0] & 1, 0, "expired");
        // The MainDevice acknowledges, returns to OP and resets the fault.
        assert_eq!(main.al(0x1000, AlState::Op), (AlState::Op as u8, 0));
    }
}
