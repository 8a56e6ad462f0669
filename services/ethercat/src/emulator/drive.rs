//! An emulated servo drive of the CiA 402 profile in cyclic synchronous torque mode: its
//! object dictionary, its PDO mapping (configurable over CoE in PRE-OP, as a MainDevice
//! configures a real drive), its power state machine, and the torque it puts on its joint.

use super::coe::SdoServer;
use super::od::{self, Access, DataType, Dictionary, Mapped, abort};
use super::sii::{Identity, Pdo, PdoEntry};
use crate::al::{AlState, AlStatusCode};
use crate::cia402::{
    self, AxisScale, Command, DriveState, control, error_code, index as obj, status,
};

/// What one emulated drive is.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DriveSpec {
    /// The identity it reports.
    pub identity: Identity,
    /// Its configured station alias (SII word 4).
    pub alias: u16,
    /// Its name (SII and 0x1008): the product's, the same for drives of one kind.
    #[serde(default = "default_name")]
    pub name: String,
    /// How its units relate to the joint's.
    pub scale: AxisScale,
    /// Its torque limit (0x6072), per mille of the rated torque.
    pub max_torque_per_mille: u16,
}

fn default_name() -> String {
    "sandcell servo drive".to_owned()
}

/// Mapping entries a PDO may hold.
const MAX_MAPPED: u8 = 8;
/// The longest PDO, bytes.
const MAX_PDO_BYTES: usize = 32;

/// The receive PDO a drive starts with (outputs: controlword, target torque, mode).
pub fn default_rx_pdo() -> Pdo {
    let e =
        |index, bits, kind, name| PdoEntry { mapped: Mapped { index, sub: 0, bits }, kind, name };
    Pdo {
        index: obj::RXPDO_MAPPING,
        name: "Outputs",
        sync_manager: 2,
        entries: vec![
            e(obj::CONTROLWORD, 16, Some(DataType::U16), "Controlword"),
            e(obj::TARGET_TORQUE, 16, Some(DataType::I16), "Target torque"),
            e(obj::MODES_OF_OPERATION, 8, Some(DataType::I8), "Modes of operation"),
            e(0, 8, None, ""),
        ],
    }
}

/// The transmit PDO a drive starts with (inputs: statusword, position, velocity, torque,
/// error code).
pub fn default_tx_pdo() -> Pdo {
    let e =
        |index, bits, kind, name| PdoEntry { mapped: Mapped { index, sub: 0, bits }, kind, name };
    Pdo {
        index: obj::TXPDO_MAPPING,
        name: "Inputs",
        sync_manager: 3,
        entries: vec![
            e(obj::STATUSWORD, 16, Some(DataType::U16), "Statusword"),
            e(obj::POSITION_ACTUAL, 32, Some(DataType::I32), "Position actual value"),
            e(obj::VELOCITY_ACTUAL, 32, Some(DataType::I32), "Velocity actual value"),
            e(obj::TORQUE_ACTUAL, 16, Some(DataType::I16), "Torque actual value"),
            e(obj::ERROR_CODE, 16, Some(DataType::U16), "Error code"),
        ],
    }
}

/// One emulated drive.
#[derive(Debug, Clone)]
pub struct Drive {
    spec: DriveSpec,
    od: Dictionary,
    state: DriveState,
    /// The controlword the state machine last acted on (for the fault reset's edge).
    last_controlword: u16,
    /// A fault raised since the last cycle, by its error code.
    pending_fault: Option<u16>,
    /// Cycles spent in quick stop active.
    quick_stop_cycles: u32,
    al: AlState,
    /// The PDO mappings in force since SAFE-OP.
    rx_map: Vec<Mapped>,
    tx_map: Vec<Mapped>,
}

impl Drive {
    /// A drive at power-on: switch on disabled, the default PDO mapping.
    pub fn new(spec: DriveSpec) -> Self {
        let mut od = Dictionary::default();
        let u32b = |v: u32| v.to_le_bytes();
        use Access::{Ro, Rw, RwPreOp};
        use DataType::*;
        od.insert(obj::DEVICE_TYPE, 0, U32, Ro, &u32b(cia402::DEVICE_TYPE_SERVO));
        od.insert(obj::ERROR_REGISTER, 0, U8, Ro, &[0]);
        od.insert(obj::DEVICE_NAME, 0, Str, Ro, spec.name.as_bytes());
        od.insert(obj::IDENTITY, 0, U8, Ro, &[4]);
        let id = spec.identity;
        for (sub, value) in [(1, id.vendor), (2, id.product), (3, id.revision), (4, id.serial)] {
            od.insert(obj::IDENTITY, sub, U32, Ro, &u32b(value));
        }
        for pdo in [default_rx_pdo(), default_tx_pdo()] {
            od.insert(pdo.index, 0, U8, RwPreOp, &[pdo.entries.len() as u8]);
            for sub in 1..=MAX_MAPPED {
                let word = pdo.entries.get(usize::from(sub) - 1).map_or(0, |e| e.mapped.word());
                od.insert(pdo.index, sub, U32, RwPreOp, &u32b(word));
            }
        }
        od.insert(obj::SM_TYPES, 0, U8, Ro, &[4]);
        for sub in 1..=4u8 {
            od.insert(obj::SM_TYPES, sub, U8, Ro, &[sub]);
        }
        for (assign, pdo) in
            [(obj::SM2_ASSIGN, obj::RXPDO_MAPPING), (obj::SM3_ASSIGN, obj::TXPDO_MAPPING)]
        {
            od.insert(assign, 0, U8, RwPreOp, &[1]);
            od.insert(assign, 1, U16, RwPreOp, &pdo.to_le_bytes());
        }
        for parameters in [obj::SM2_PARAMETERS, obj::SM3_PARAMETERS] {
            od.insert(parameters, 0, U8, Ro, &[2]);
            // Synchronous with the sync manager 2 event; a 1 ms cycle.
            od.insert(parameters, 1, U16, RwPreOp, &1u16.to_le_bytes());
            od.insert(parameters, 2, U32, RwPreOp, &u32b(1_000_000));
        }
        od.insert_mappable(obj::ERROR_CODE, 0, U16, Ro, &[0, 0]);
        od.insert_mappable(obj::CONTROLWORD, 0, U16, Rw, &[0, 0]);
        od.insert_mappable(obj::STATUSWORD, 0, U16, Ro, &[0, 0]);
        od.insert(
            obj::QUICK_STOP_OPTION,
            0,
            I16,
            Rw,
            &cia402::QUICK_STOP_THEN_DISABLED.to_le_bytes(),
        );
        od.insert_mappable(obj::MODES_OF_OPERATION, 0, I8, Rw, &[0]);
        od.insert_mappable(obj::MODES_DISPLAY, 0, I8, Ro, &[0]);
        od.insert_mappable(obj::POSITION_ACTUAL, 0, I32, Ro, &[0; 4]);
        od.insert_mappable(obj::VELOCITY_ACTUAL, 0, I32, Ro, &[0; 4]);
        od.insert_mappable(obj::TARGET_TORQUE, 0, I16, Rw, &[0, 0]);
        od.insert_mappable(obj::MAX_TORQUE, 0, U16, Rw, &spec.max_torque_per_mille.to_le_bytes());
        let rated_mnm = (spec.scale.rated_torque_nm * 1e3).round() as u32;
        od.insert(obj::RATED_TORQUE, 0, U32, Ro, &u32b(rated_mnm));
        od.insert_mappable(obj::TORQUE_ACTUAL, 0, I16, Ro, &[0, 0]);
        od.insert(obj::SUPPORTED_MODES, 0, U32, Ro, &u32b(cia402::SUPPORTS_CST));
        let mut drive = Self {
            spec,
            od,
            state: DriveState::SwitchOnDisabled,
            last_controlword: 0,
            pending_fault: None,
            quick_stop_cycles: 0,
            al: AlState::Init,
            rx_map: Vec::new(),
            tx_map: Vec::new(),
        };
        drive.rx_map = drive.assigned(obj::SM2_ASSIGN);
        drive.tx_map = drive.assigned(obj::SM3_ASSIGN);
        drive.refresh_status();
        drive
    }

    /// What the drive is.
    pub fn spec(&self) -> &DriveSpec {
        &self.spec
    }

    /// The power state machine's state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The error code of the last fault (0: none).
    pub fn error_code(&self) -> u16 {
        self.od.uint(obj::ERROR_CODE, 0) as u16
    }

    /// The object dictionary.
    pub fn dictionary(&self) -> &Dictionary {
        &self.od
    }

    /// The PDO mapping assigned to a sync manager (0x1C12 or 0x1C13) now.
    fn assigned(&self, assign: u16) -> Vec<Mapped> {
        let mut out = Vec::new();
        for i in 1..=self.od.uint(assign, 0) as u8 {
            let pdo = self.od.uint(assign, i) as u16;
            for sub in 1..=self.od.uint(pdo, 0) as u8 {
                out.push(Mapped::from_word(self.od.uint(pdo, sub) as u32));
            }
        }
        out
    }

    /// The outputs' and inputs' lengths, bytes, of the mapping assigned now.
    pub fn pdo_bytes(&self) -> (usize, usize) {
        let bytes = |map: &[Mapped]| map.iter().map(|m| usize::from(m.bits)).sum::<usize>() / 8;
        (bytes(&self.assigned(obj::SM2_ASSIGN)), bytes(&self.assigned(obj::SM3_ASSIGN)))
    }

    /// The SubDevice's state machine changed; `sm_lengths` are the sync managers 2 and 3's
    /// configured lengths. Entering SAFE-OP fixes the PDO mapping (refused with the AL status
    /// code when the sync managers do not match it); leaving OP with the power stage on is a
    /// fault, as the outputs stop being valid.
    pub fn al_changed(
        &mut self,
        to: AlState,
        sm_lengths: (usize, usize),
    ) -> Result<(), AlStatusCode> {
        let from = self.al;
        if from == AlState::PreOp && to == AlState::SafeOp {
            let (rx, tx) = self.pdo_bytes();
            if sm_lengths.0 != rx {
                return Err(AlStatusCode::INVALID_OUTPUT_CONFIGURATION);
            }
            if sm_lengths.1 != tx {
                return Err(AlStatusCode::INVALID_INPUT_CONFIGURATION);
            }
            self.rx_map = self.assigned(obj::SM2_ASSIGN);
            self.tx_map = self.assigned(obj::SM3_ASSIGN);
        }
        self.al = to;
        if from == AlState::Op && to != AlState::Op {
            self.lose_outputs();
        }
        Ok(())
    }

    /// The outputs stopped being valid (OP left, the sync manager watchdog ran out): with
    /// the power stage on, a fault; otherwise switch on disabled.
    pub fn lose_outputs(&mut self) {
        use DriveState::*;
        match self.state {
            SwitchedOn | OperationEnabled | QuickStopActive => {
                self.fault_now(error_code::COMMUNICATION_LOST);
            }
            Fault | FaultReactionActive => {}
            _ => self.state = SwitchOnDisabled,
        }
        self.refresh_status();
    }

    /// A fault the drive detects (over-current, say): it reacts on its next cycle.
    pub fn raise_fault(&mut self, code: u16) {
        self.pending_fault = Some(code);
    }

    fn fault_now(&mut self, code: u16) {
        self.state = DriveState::Fault;
        self.od.set(obj::ERROR_CODE, 0, &code.to_le_bytes());
        self.od.set(obj::ERROR_REGISTER, 0, &[0x01]);
    }

    /// Takes the outputs of one process-data exchange (the sync manager 2 buffer).
    pub fn write_outputs(&mut self, buffer: &[u8]) {
        let mut at = 0;
        for mapped in self.rx_map.clone() {
            let n = usize::from(mapped.bits / 8);
            if !mapped.is_gap()
                && let Some(bytes) = buffer.get(at..at + n)
            {
                self.od.set(mapped.index, mapped.sub, bytes);
            }
            at += n;
        }
    }

    /// Fills the inputs of one process-data exchange (the sync manager 3 buffer).
    pub fn read_inputs(&self, buffer: &mut [u8]) {
        let mut at = 0;
        for mapped in &self.tx_map {
            let n = usize::from(mapped.bits / 8);
            if !mapped.is_gap()
                && let (Some(entry), Some(out)) =
                    (self.od.get(mapped.index, mapped.sub), buffer.get_mut(at..at + n))
            {
                let len = entry.value.len().min(n);
                out[..len].copy_from_slice(&entry.value[..len]);
            }
            at += n;
        }
    }

    /// One cycle of the drive: the power state machine acts on the controlword.
    pub fn cycle(&mut self) {
        use DriveState::*;
        let word = self.od.uint(obj::CONTROLWORD, 0) as u16;
        let reset_edge =
            word & control::FAULT_RESET != 0 && self.last_controlword & control::FAULT_RESET == 0;
        self.last_controlword = word;
        if let Some(code) = self.pending_fault.take() {
            self.od.set(obj::ERROR_CODE, 0, &code.to_le_bytes());
            self.od.set(obj::ERROR_REGISTER, 0, &[0x01]);
            self.state = FaultReactionActive;
        } else {
            self.state = match self.state {
                NotReadyToSwitchOn => SwitchOnDisabled,
                FaultReactionActive => Fault,
                Fault if reset_edge => {
                    self.od.set(obj::ERROR_CODE, 0, &[0, 0]);
                    self.od.set(obj::ERROR_REGISTER, 0, &[0]);
                    SwitchOnDisabled
                }
                Fault => Fault,
                // Quick stop option 2: once stopped (the brake holds), switch on disabled.
                QuickStopActive if self.quick_stop_cycles > 0 => SwitchOnDisabled,
                state => match Command::from_controlword(word) {
                    // Power only with valid outputs: in OP.
                    Some(Command::Shutdown | Command::SwitchOn | Command::EnableOperation)
                        if self.al != AlState::Op =>
                    {
                        state
                    }
                    Some(command) => cia402::transition(state, command),
                    None => state,
                },
            };
        }
        self.quick_stop_cycles =
            if self.state == QuickStopActive { self.quick_stop_cycles + 1 } else { 0 };
        let mode = self.od.int(obj::MODES_OF_OPERATION, 0) as i8;
        let display = if mode == cia402::MODE_CST { mode } else { 0 };
        self.od.set(obj::MODES_DISPLAY, 0, &display.to_le_bytes());
        self.refresh_status();
    }

    /// The target torque after the torque limit, per mille, and whether the limit cut it.
    fn limited_target(&self) -> (i16, bool) {
        let target = self.od.int(obj::TARGET_TORQUE, 0);
        let max = self.od.uint(obj::MAX_TORQUE, 0).min(i16::MAX as u64) as i64;
        let limited = target.clamp(-max, max);
        (limited as i16, limited != target)
    }

    /// The joint effort the drive applies now (N or N·m): `None` while it does not drive its
    /// motor (the brake holds the joint).
    pub fn effort(&self) -> Option<f64> {
        let mode = self.od.int(obj::MODES_DISPLAY, 0) as i8;
        (self.state == DriveState::OperationEnabled && mode == cia402::MODE_CST)
            .then(|| self.spec.scale.effort(self.limited_target().0))
    }

    /// What the joint did: its position, velocity and the effort applied (joint units).
    pub fn set_feedback(&mut self, position: f64, velocity: f64, effort: f64) {
        let scale = self.spec.scale;
        self.od.set_int(obj::POSITION_ACTUAL, 0, i64::from(scale.counts(position)));
        self.od.set_int(obj::VELOCITY_ACTUAL, 0, i64::from(scale.counts_per_s(velocity)));
        self.od.set_int(obj::TORQUE_ACTUAL, 0, i64::from(scale.per_mille(effort)));
    }

    fn refresh_status(&mut self) {
        let mut word = self.state.statusword_bits() | status::REMOTE;
        if self.state == DriveState::OperationEnabled {
            let mode = self.od.int(obj::MODES_DISPLAY, 0) as i8;
            if mode == cia402::MODE_CST {
                word |= status::FOLLOWS_TARGET;
            }
            if self.limited_target().1 {
                word |= status::INTERNAL_LIMIT;
            }
        }
        self.od.set(obj::STATUSWORD, 0, &word.to_le_bytes());
    }
}

impl SdoServer for Drive {
    fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        self.od.upload(index, sub)
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let pre_op = self.al == AlState::PreOp;
        self.od.check_download(index, sub, data, pre_op)?;
        let value = {
            let mut bytes = [0u8; 4];
            bytes[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
            u32::from_le_bytes(bytes)
        };
        match index {
            obj::RXPDO_MAPPING | obj::TXPDO_MAPPING if sub == 0 => {
                if value > u32::from(MAX_MAPPED) {
                    return Err(abort::VALUE_RANGE);
                }
                let entries: Vec<Mapped> = (1..=value as u8)
                    .map(|s| Mapped::from_word(self.od.uint(index, s) as u32))
                    .collect();
                od::check_mapping(&self.od, &entries, index == obj::RXPDO_MAPPING, MAX_PDO_BYTES)?;
            }
            obj::RXPDO_MAPPING | obj::TXPDO_MAPPING | obj::SM2_ASSIGN | obj::SM3_ASSIGN
                if sub != 0 && self.od.uint(index, 0) != 0 =>
            {
                // Entries change only while the count is 0 (CiA 301).
                return Err(abort::DEVICE_STATE);
            }
            obj::SM2_ASSIGN | obj::SM3_ASSIGN if sub == 0 && value > 1 => {
                return Err(abort::VALUE_RANGE);
            }
            obj::SM2_ASSIGN if sub == 1 && value != u32::from(obj::RXPDO_MAPPING) => {
                return Err(abort::VALUE_RANGE);
            }
            obj::SM3_ASSIGN if sub == 1 && value != u32::from(obj::TXPDO_MAPPING) => {
                return Err(abort::VALUE_RANGE);
            }
            _ => {}
        }
        self.od.set(index, sub, data);
        if index == obj::CONTROLWORD {
            self.cycle();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn spec() -> DriveSpec {
        DriveSpec {
            identity: Identity {
                vendor: 0x0000_0AB5,
                product: 0x5343_0402,
                revision: 1,
                serial: 7,
            },
            alias: 0,
            name: "sandcell emulated servo drive".to_owned(),
            scale: AxisScale {
                counts_per_unit: 1e6,
                rated_torque_nm: 1.27,
                effort_per_motor_torque: 100.0,
            },
            max_torque_per_mille: 3000,
        }
    }

    fn outputs(controlword: u16, torque: i16, mode: i8) -> [u8; 6] {
        let mut out = [0u8; 6];
        out[0..2].copy_from_slice(&controlword.to_le_bytes());
        out[2..4].copy_from_slice(&torque.to_le_bytes());
        out[4] = mode as u8;
        out
    }

    fn statusword(drive: &Drive) -> u16 {
        let mut inputs = [0u8; 14];
        drive.read_inputs(&mut inputs);
        u16::from_le_bytes([inputs[0], inputs[1]])
    }

    fn in_op() -> Drive {
        let mut drive = Drive::new(spec());
        for to in [AlState::PreOp, AlState::SafeOp, AlState::Op] {
            drive.al_changed(to, (6, 14)).unwrap();
        }
        drive
    }

    #[test]
    fn the_start_up_walk_in_op_drives_the_joint_with_the_limited_torque() {
        let mut drive = in_op();
        assert_eq!(
            DriveState::from_statusword(statusword(&drive)),
            Some(DriveState::SwitchOnDisabled)
        );
        for command in [Command::Shutdown, Command::SwitchOn, Command::EnableOperation] {
            drive.write_outputs(&outputs(command.controlword(), 500, cia402::MODE_CST));
            drive.cycle();
        }
        assert_eq!(drive.state(), DriveState::OperationEnabled);
        let word = statusword(&drive);
        assert_eq!(word & status::FOLLOWS_TARGET, status::FOLLOWS_TARGET);
        assert!((drive.effort().unwrap() - 0.5 * 1.27 * 100.0).abs() < 1e-9);
        drive.write_outputs(&outputs(
            Command::EnableOperation.controlword(),
            5000,
            cia402::MODE_CST,
        ));
        drive.cycle();
        assert!((drive.effort().unwrap() - 3.0 * 1.27 * 100.0).abs() < 1e-9);
        assert_eq!(statusword(&drive) & status::INTERNAL_LIMIT, status::INTERNAL_LIMIT);
        // Another mode: the joint is not driven.
        drive.write_outputs(&outputs(Command::EnableOperation.controlword(), 500, 8));
        drive.cycle();
        assert_eq!(drive.effort(), None);
    }

    #[test]
    fn power_needs_op_a_fault_needs_a_reset_edge_and_losing_op_faults_a_powered_drive() {
        let mut drive = Drive::new(spec());
        drive.al_changed(AlState::PreOp, (0, 0)).unwrap();
        drive
            .download(obj::CONTROLWORD, 0, &Command::Shutdown.controlword().to_le_bytes())
            .unwrap();
        assert_eq!(drive.state(), DriveState::SwitchOnDisabled, "no power in PRE-OP");
        let mut drive = in_op();
        for command in [Command::Shutdown, Command::EnableOperation] {
            drive.write_outputs(&outputs(command.controlword(), 0, cia402::MODE_CST));
            drive.cycle();
        }
        assert_eq!(drive.state(), DriveState::OperationEnabled);
        drive.raise_fault(error_code::OVER_CURRENT);
        drive.cycle();
        assert_eq!(drive.state(), DriveState::FaultReactionActive);
        drive.cycle();
        assert_eq!((drive.state(), drive.error_code()), (DriveState::Fault, 0x2310));
        assert_eq!(drive.effort(), None);
        drive.write_outputs(&outputs(control::FAULT_RESET, 0, cia402::MODE_CST));
        drive.cycle();
        assert_eq!((drive.state(), drive.error_code()), (DriveState::SwitchOnDisabled, 0));
        for command in [Command::Shutdown, Command::EnableOperation] {
            drive.write_outputs(&outputs(command.controlword(), 0, cia402::MODE_CST));
            drive.cycle();
        }
        drive.al_changed(AlState::SafeOp, (6, 14)).unwrap();
        assert_eq!(
            (drive.state(), drive.error_code()),
            (DriveState::Fault, error_code::COMMUNICATION_LOST)
        );
    }

    #[test]
    fn a_quick_stop_brakes_and_ends_switch_on_disabled() {
        let mut drive = in_op();
        for command in [Command::Shutdown, Command::EnableOperation, Command::QuickStop] {
            drive.write_outputs(&outputs(command.controlword(), 100, cia402::MODE_CST));
            drive.cycle();
        }
        assert_eq!(drive.state(), DriveState::QuickStopActive);
        assert_eq!(drive.effort(), None);
        drive.cycle();
        assert_eq!(drive.state(), DriveState::SwitchOnDisabled);
    }

    #[test]
    fn the_mapping_changes_only_in_pre_op_with_its_count_zero_and_must_match_the_sync_managers() {
        let mut drive = Drive::new(spec());
        drive.al_changed(AlState::PreOp, (0, 0)).unwrap();
        let word = |m: Mapped| m.word().to_le_bytes();
        let status_only = Mapped { index: obj::STATUSWORD, sub: 0, bits: 16 };
        assert_eq!(
            drive.download(obj::TXPDO_MAPPING, 1, &word(status_only)),
            Err(abort::DEVICE_STATE)
        );
        drive.download(obj::TXPDO_MAPPING, 0, &[0]).unwrap();
        drive.download(obj::TXPDO_MAPPING, 1, &word(status_only)).unwrap();
        let target = Mapped { index: obj::TARGET_TORQUE, sub: 0, bits: 16 };
        drive.download(obj::TXPDO_MAPPING, 2, &word(target)).unwrap();
        drive.download(obj::TXPDO_MAPPING, 0, &[2]).unwrap();
        drive.download(obj::RXPDO_MAPPING, 0, &[0]).unwrap();
        drive.download(obj::RXPDO_MAPPING, 1, &word(status_only)).unwrap();
        assert_eq!(drive.download(obj::RXPDO_MAPPING, 0, &[1]), Err(abort::NOT_MAPPABLE));
        drive.download(obj::RXPDO_MAPPING, 1, &word(target)).unwrap();
        drive.download(obj::RXPDO_MAPPING, 0, &[1]).unwrap();
        assert_eq!(drive.pdo_bytes(), (2, 4));
        assert_eq!(
            drive.al_changed(AlState::SafeOp, (6, 14)),
            Err(AlStatusCode::INVALID_OUTPUT_CONFIGURATION)
        );
        drive.al_changed(AlState::SafeOp, (2, 4)).unwrap();
        assert_eq!(drive.download(obj::RXPDO_MAPPING, 0, &[0]), Err(abort::DEVICE_STATE));
        drive.set_feedback(0.0, 0.0, 0.0);
        let mut inputs = [0u8; 4];
        drive.write_outputs(&(-7i16).to_le_bytes());
        drive.read_inputs(&mut inputs);
        assert_eq!(i16::from_le_bytes([inputs[2], inputs[3]]), -7, "the target torque read back");
    }
}
