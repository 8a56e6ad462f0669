//! The object dictionary of an emulated drive: every object a MainDevice reads or writes over
//! CoE, with its type, its access and whether a PDO may map it.

use std::collections::BTreeMap;

/// A CoE data type (ETG.1000.6 base data types).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// INTEGER8.
    I8,
    /// INTEGER16.
    I16,
    /// INTEGER32.
    I32,
    /// UNSIGNED8.
    U8,
    /// UNSIGNED16.
    U16,
    /// UNSIGNED32.
    U32,
    /// VISIBLE_STRING.
    Str,
}

impl DataType {
    /// The type's code in the dictionary (and in SII PDO entries).
    pub fn code(self) -> u8 {
        match self {
            Self::I8 => 0x02,
            Self::I16 => 0x03,
            Self::I32 => 0x04,
            Self::U8 => 0x05,
            Self::U16 => 0x06,
            Self::U32 => 0x07,
            Self::Str => 0x09,
        }
    }

    /// The size of a value, bytes (`None` for a string).
    pub fn size(self) -> Option<usize> {
        match self {
            Self::I8 | Self::U8 => Some(1),
            Self::I16 | Self::U16 => Some(2),
            Self::I32 | Self::U32 => Some(4),
            Self::Str => None,
        }
    }
}

/// Who may write an object, and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only.
    Ro,
    /// Read and write in every state.
    Rw,
    /// Read always, write only in PRE-OP (communication parameters, PDO mapping).
    RwPreOp,
}

/// One object entry (an index and sub-index).
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Its type.
    pub kind: DataType,
    /// Who may write it.
    pub access: Access,
    /// Whether a PDO may map it.
    pub mappable: bool,
    /// Its value, little-endian.
    pub value: Vec<u8>,
}

/// SDO abort codes (ETG.1000.6 Table 41).
pub mod abort {
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND_UNKNOWN: u32 = 0x0504_0001;
    /// Unsupported access to an object.
    pub const UNSUPPORTED_ACCESS: u32 = 0x0601_0000;
    /// Attempt to write a read-only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// The object does not exist in the object dictionary.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// The object cannot be mapped into the PDO.
    pub const NOT_MAPPABLE: u32 = 0x0604_0041;
    /// The number and length of the objects to be mapped exceeds the PDO length.
    pub const PDO_TOO_LONG: u32 = 0x0604_0042;
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: u32 = 0x0607_0010;
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    /// Value range of parameter exceeded.
    pub const VALUE_RANGE: u32 = 0x0609_0030;
    /// Data cannot be transferred or stored because of the present device state.
    pub const DEVICE_STATE: u32 = 0x0800_0022;
}

/// The dictionary: entries by index and sub-index.
#[derive(Debug, Clone, Default)]
pub struct Dictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

impl Dictionary {
    /// Adds (or replaces) an entry whose value is the little-endian bytes `value`.
    pub fn insert(&mut self, index: u16, sub: u8, kind: DataType, access: Access, value: &[u8]) {
        let mappable = false;
        self.entries.insert((index, sub), Entry { kind, access, mappable, value: value.to_vec() });
    }

    /// Adds an entry a PDO may map.
    pub fn insert_mappable(
        &mut self,
        index: u16,
        sub: u8,
        kind: DataType,
        access: Access,
        value: &[u8],
    ) {
        self.insert(index, sub, kind, access, value);
        if let Some(entry) = self.entries.get_mut(&(index, sub)) {
            entry.mappable = true;
        }
    }

    /// The entry, if it exists.
    pub fn get(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.entries.get(&(index, sub))
    }

    /// Whether the object (any sub-index of it) exists.
    pub fn has_object(&self, index: u16) -> bool {
        self.entries.range((index, 0)..=(index, u8::MAX)).next().is_some()
    }

    /// Reads an entry for an SDO upload: its bytes, or the abort code.
    pub fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        match self.entries.get(&(index, sub)) {
            Some(entry) => Ok(entry.value.clone()),
            None if self.has_object(index) => Err(abort::NO_SUBINDEX),
            None => Err(abort::NO_OBJECT),
        }
    }

    /// Checks an SDO download of `data` to an entry in PRE-OP (`pre_op`) or a later state,
    /// without storing it.
    pub fn check_download(
        &self,
        index: u16,
        sub: u8,
        data: &[u8],
        pre_op: bool,
    ) -> Result<(), u32> {
        let entry = match self.entries.get(&(index, sub)) {
            Some(entry) => entry,
            None if self.has_object(index) => return Err(abort::NO_SUBINDEX),
            None => return Err(abort::NO_OBJECT),
        };
        match entry.access {
            Access::Ro => return Err(abort::READ_ONLY),
            Access::RwPreOp if !pre_op => return Err(abort::DEVICE_STATE),
            _ => {}
        }
        match entry.kind.size() {
            Some(size) if size != data.len() => Err(abort::LENGTH_MISMATCH),
            _ => Ok(()),
        }
    }

    /// Stores a value (after [`Dictionary::check_download`], or the drive's own update).
    pub fn set(&mut self, index: u16, sub: u8, data: &[u8]) {
        if let Some(entry) = self.entries.get_mut(&(index, sub)) {
            entry.value.clear();
            entry.value.extend_from_slice(data);
        }
    }

    /// The value as an unsigned integer (0 for a missing entry or a string).
    pub fn uint(&self, index: u16, sub: u8) -> u64 {
        self.entries.get(&(index, sub)).map_or(0, |e| {
            let mut bytes = [0u8; 8];
            let n = e.value.len().min(8);
            bytes[..n].copy_from_slice(&e.value[..n]);
            u64::from_le_bytes(bytes)
        })
    }

    /// The value as a signed integer of its own width (0 for a missing entry or a string).
    pub fn int(&self, index: u16, sub: u8) -> i64 {
        let Some(entry) = self.entries.get(&(index, sub)) else { return 0 };
        let raw = self.uint(index, sub);
        match entry.kind {
            DataType::I8 => i64::from(raw as u8 as i8),
            DataType::I16 => i64::from(raw as u16 as i16),
            DataType::I32 => i64::from(raw as u32 as i32),
            _ => raw as i64,
        }
    }

    /// Sets an integer value, truncated to the entry's width.
    pub fn set_int(&mut self, index: u16, sub: u8, value: i64) {
        if let Some(entry) = self.entries.get_mut(&(index, sub)) {
            let n = entry.kind.size().unwrap_or(0);
            let bytes = value.to_le_bytes();
            entry.value.clear();
            entry.value.extend_from_slice(&bytes[..n]);
        }
    }
}

/// One entry of a PDO mapping: the object, its sub-index and its length in bits (index 0:
/// a gap of that many bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mapped {
    /// Object index (0: padding).
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length, bits.
    pub bits: u8,
}

impl Mapped {
    /// The mapping entry's u32 (index in the high word, sub-index, bit length).
    pub fn word(self) -> u32 {
        (u32::from(self.index) << 16) | (u32::from(self.sub) << 8) | u32::from(self.bits)
    }

    /// The entry a mapping u32 names.
    pub fn from_word(word: u32) -> Self {
        Self { index: (word >> 16) as u16, sub: (word >> 8) as u8, bits: word as u8 }
    }

    /// Whether the entry is a gap (index 0, or a data type's index, as ETG.1000.6 allows).
    pub fn is_gap(self) -> bool {
        self.index <= 0x0007
    }
}

/// Checks a PDO mapping against the dictionary: every entry exists, may be mapped (and, for
/// an RxPDO, be written), is byte-aligned and as long as its object; the PDO fits
/// `max_bytes`. Returns the PDO's length in bytes, or the abort code.
pub fn check_mapping(
    od: &Dictionary,
    entries: &[Mapped],
    rx: bool,
    max_bytes: usize,
) -> Result<usize, u32> {
    let mut bits = 0usize;
    for mapped in entries {
        if mapped.bits == 0 || mapped.bits % 8 != 0 {
            return Err(abort::NOT_MAPPABLE);
        }
        if !mapped.is_gap() {
            let entry = od.get(mapped.index, mapped.sub).ok_or(abort::NO_OBJECT)?;
            let writable = entry.access != Access::Ro;
            if !entry.mappable || (rx && !writable) {
                return Err(abort::NOT_MAPPABLE);
            }
            if entry.kind.size() != Some(usize::from(mapped.bits / 8)) {
                return Err(abort::LENGTH_MISMATCH);
            }
        }
        bits += usize::from(mapped.bits);
    }
    if bits / 8 > max_bytes {
        return Err(abort::PDO_TOO_LONG);
    }
    Ok(bits / 8)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dictionary() -> Dictionary {
        let mut od = Dictionary::default();
        od.insert_mappable(0x6040, 0, DataType::U16, Access::Rw, &[0, 0]);
        od.insert_mappable(0x6041, 0, DataType::U16, Access::Ro, &[0x40, 0]);
        od.insert(0x1018, 0, DataType::U8, Access::Ro, &[4]);
        od.insert(0x1018, 1, DataType::U32, Access::Ro, &0x1234u32.to_le_bytes());
        od.insert(0x1C32, 1, DataType::U16, Access::RwPreOp, &[0, 0]);
        od
    }

    #[test]
    fn uploads_and_downloads_abort_with_the_profiles_codes() {
        let od = dictionary();
        assert_eq!(od.upload(0x1018, 1), Ok(0x1234u32.to_le_bytes().to_vec()));
        assert_eq!(od.upload(0x1018, 9), Err(abort::NO_SUBINDEX));
        assert_eq!(od.upload(0x2000, 0), Err(abort::NO_OBJECT));
        assert_eq!(od.check_download(0x6041, 0, &[0, 0], true), Err(abort::READ_ONLY));
        assert_eq!(od.check_download(0x6040, 0, &[0], true), Err(abort::LENGTH_MISMATCH));
        assert_eq!(od.check_download(0x1C32, 1, &[1, 0], false), Err(abort::DEVICE_STATE));
        assert_eq!(od.check_download(0x1C32, 1, &[1, 0], true), Ok(()));
    }

    #[test]
    fn a_mapping_is_checked_entry_by_entry() {
        let od = dictionary();
        let control = Mapped { index: 0x6040, sub: 0, bits: 16 };
        let status = Mapped { index: 0x6041, sub: 0, bits: 16 };
        let gap = Mapped { index: 0, sub: 0, bits: 8 };
        assert_eq!(Mapped::from_word(control.word()), control);
        assert_eq!(check_mapping(&od, &[control, gap], true, 8), Ok(3));
        assert_eq!(check_mapping(&od, &[status], true, 8), Err(abort::NOT_MAPPABLE));
        assert_eq!(check_mapping(&od, &[status], false, 8), Ok(2));
        assert_eq!(
            check_mapping(&od, &[Mapped { bits: 8, ..status }], false, 8),
            Err(abort::LENGTH_MISMATCH)
        );
        assert_eq!(check_mapping(&od, &[status, status], false, 3), Err(abort::PDO_TOO_LONG));
        assert_eq!(
            check_mapping(&od, &[Mapped { index: 0x6050, sub: 0, bits: 16 }], false, 8),
            Err(abort::NO_OBJECT)
        );
    }
}
