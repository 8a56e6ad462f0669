//! The SubDevice Information Interface (SII) EEPROM of an emulated drive (ETG.1000.6 §5.4,
//! ETG.2010): the identity in its fixed words, the mailbox layout, and the categories a
//! MainDevice reads: strings, general, FMMUs, sync managers, the PDOs.

use super::od::{DataType, Mapped};

/// The identity a SubDevice reports (SII words 0x0008..0x000F and object 0x1018).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Identity {
    /// Vendor id (ETG-assigned).
    pub vendor: u32,
    /// Product code.
    pub product: u32,
    /// Revision number.
    pub revision: u32,
    /// Serial number.
    pub serial: u32,
}

/// Where the mailboxes and the process data sit in the SubDevice's memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The write mailbox (MainDevice to SubDevice, SM0): start and size.
    pub mailbox_out: (u16, u16),
    /// The read mailbox (SubDevice to MainDevice, SM1).
    pub mailbox_in: (u16, u16),
    /// The outputs' buffer (SM2) start.
    pub outputs: u16,
    /// The inputs' buffer (SM3) start.
    pub inputs: u16,
}

impl Default for Layout {
    fn default() -> Self {
        Self {
            mailbox_out: (0x1000, 128),
            mailbox_in: (0x1080, 128),
            outputs: 0x1100,
            inputs: 0x1180,
        }
    }
}

/// One PDO entry as the SII describes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    /// The mapped object.
    pub mapped: Mapped,
    /// Its type (gaps: none).
    pub kind: Option<DataType>,
    /// Its name.
    pub name: &'static str,
}

/// One PDO as the SII describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pdo {
    /// The PDO's index (0x1600.., 0x1A00..).
    pub index: u16,
    /// Its name.
    pub name: &'static str,
    /// The sync manager it is assigned to.
    pub sync_manager: u8,
    /// Its entries.
    pub entries: Vec<PdoEntry>,
}

impl Pdo {
    /// Its length, bytes.
    pub fn bytes(&self) -> u16 {
        self.entries.iter().map(|e| u16::from(e.mapped.bits)).sum::<u16>().div_ceil(8)
    }
}

/// What the SII holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiiContents {
    /// The identity.
    pub identity: Identity,
    /// The configured station alias (word 0x0004).
    pub alias: u16,
    /// The device's name, order code and group.
    pub name: String,
    /// The memory layout.
    pub layout: Layout,
    /// The default receive PDO (outputs) and transmit PDO (inputs).
    pub rx: Pdo,
    /// The transmit PDO.
    pub tx: Pdo,
}

/// The SII category types used.
mod category {
    pub const STRINGS: u16 = 10;
    pub const GENERAL: u16 = 30;
    pub const FMMU: u16 = 40;
    pub const SYNC_MANAGER: u16 = 41;
    pub const TXPDO: u16 = 50;
    pub const RXPDO: u16 = 51;
    pub const END: u16 = 0xFFFF;
}

/// CRC-8 over the first 7 words of the SII (polynomial x⁸+x²+x+1, initial value 0xFF), as
/// the ESC checks it when it loads its configuration.
pub fn checksum(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for &byte in bytes {
        crc ^= byte;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 { (crc << 1) ^ 0x07 } else { crc << 1 };
        }
    }
    crc
}

/// Builds the EEPROM image, bytes (a whole number of words).
pub fn image(sii: &SiiContents) -> Vec<u8> {
    let mut words = [0u16; 0x40];
    // 0x0000: PDI control (no PDI: the emulated application is the PDI), PDI configuration,
    // sync impulse length, PDI configuration 2, alias, checksum at 0x0007.
    words[0x0002] = 100;
    words[0x0004] = sii.alias;
    let id = sii.identity;
    for (at, value) in
        [(0x08, id.vendor), (0x0A, id.product), (0x0C, id.revision), (0x0E, id.serial)]
    {
        words[at] = value as u16;
        words[at + 1] = (value >> 16) as u16;
    }
    let l = sii.layout;
    // Bootstrap mailboxes the same as the standard ones (no bootstrap state offered).
    (words[0x14], words[0x15], words[0x16], words[0x17]) =
        (l.mailbox_out.0, l.mailbox_out.1, l.mailbox_in.0, l.mailbox_in.1);
    (words[0x18], words[0x19], words[0x1A], words[0x1B]) =
        (l.mailbox_out.0, l.mailbox_out.1, l.mailbox_in.0, l.mailbox_in.1);
    // Mailbox protocols: CoE.
    words[0x1C] = 0x0004;
    // Size: (value + 1) kibit; version 1.
    words[0x3E] = 0x000F;
    words[0x3F] = 0x0001;
    let mut bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
    let crc = checksum(&bytes[..14]);
    bytes[14] = crc;
    bytes[15] = 0;

    // Strings, numbered from 1.
    let mut strings: Vec<String> = Vec::new();
    let mut string = |s: &str| -> u8 {
        if let Some(i) = strings.iter().position(|t| t == s) {
            return i as u8 + 1;
        }
        strings.push(s.to_owned());
        strings.len() as u8
    };
    let name = string(&sii.name);
    let group = string("Servo drives");
    let rx_name = string(sii.rx.name);
    let tx_name = string(sii.tx.name);
    let entry_names: Vec<Vec<u8>> = [&sii.rx, &sii.tx]
        .iter()
        .map(|pdo| {
            pdo.entries.iter().map(|e| if e.mapped.is_gap() { 0 } else { string(e.name) }).collect()
        })
        .collect();
    let mut strings_body = vec![strings.len() as u8];
    for s in &strings {
        strings_body.push(s.len() as u8);
        strings_body.extend_from_slice(s.as_bytes());
    }
    push_category(&mut bytes, category::STRINGS, &strings_body);

    let mut general = [0u8; 32];
    general[0] = group;
    general[2] = name;
    general[3] = name;
    // CoE details: SDO enabled, PDO assignment and configuration (no SDO information, no
    // complete access).
    general[5] = 0x01 | 0x04 | 0x08;
    general[9] = 1; // DS402 channels
    general[14] = group;
    // Physical ports 0 and 1: MII; ports 2, 3 unused.
    general[16] = 0x11;
    push_category(&mut bytes, category::GENERAL, &general);

    // FMMU 0: outputs, 1: inputs, 2: sync manager status.
    push_category(&mut bytes, category::FMMU, &[1, 2, 3, 0]);

    let mut sms = Vec::new();
    let sm = |out: &mut Vec<u8>, start: u16, len: u16, control: u8, kind: u8| {
        out.extend_from_slice(&start.to_le_bytes());
        out.extend_from_slice(&len.to_le_bytes());
        out.extend_from_slice(&[control, 0, 1, kind]);
    };
    sm(&mut sms, l.mailbox_out.0, l.mailbox_out.1, 0x26, 1);
    sm(&mut sms, l.mailbox_in.0, l.mailbox_in.1, 0x22, 2);
    sm(&mut sms, l.outputs, sii.rx.bytes(), 0x64, 3);
    sm(&mut sms, l.inputs, sii.tx.bytes(), 0x20, 4);
    push_category(&mut bytes, category::SYNC_MANAGER, &sms);

    for (pdo, pdo_name, names, kind) in [
        (&sii.tx, tx_name, &entry_names[1], category::TXPDO),
        (&sii.rx, rx_name, &entry_names[0], category::RXPDO),
    ] {
        let mut body = pdo.index.to_le_bytes().to_vec();
        body.extend_from_slice(&[pdo.entries.len() as u8, pdo.sync_manager, 0, pdo_name, 0, 0]);
        for (entry, name) in pdo.entries.iter().zip(names) {
            body.extend_from_slice(&entry.mapped.index.to_le_bytes());
            body.push(entry.mapped.sub);
            body.push(*name);
            body.push(entry.kind.map_or(0, DataType::code));
            body.push(entry.mapped.bits);
            body.extend_from_slice(&[0, 0]);
        }
        push_category(&mut bytes, kind, &body);
    }
    bytes.extend_from_slice(&category::END.to_le_bytes());
    bytes.extend_from_slice(&[0xFF, 0xFF]);
    bytes
}

fn push_category(bytes: &mut Vec<u8>, kind: u16, body: &[u8]) {
    let words = body.len().div_ceil(2);
    bytes.extend_from_slice(&kind.to_le_bytes());
    bytes.extend_from_slice(&(words as u16).to_le_bytes());
    bytes.extend_from_slice(body);
    if body.len() % 2 == 1 {
        bytes.push(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_is_the_esc_s_crc_8() {
        assert_eq!(checksum(&[]), 0xFF);
        // The CRC-8 check value of "123456789" for this polynomial and initial value.
        assert_eq!(checksum(b"123456789"), 0xFB);
    }
}
