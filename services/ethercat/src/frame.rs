//! EtherCAT frames on the wire (IEC 61158-4-12): the Ethernet header with EtherType 0x88A4,
//! the EtherCAT header, and the datagrams (command, index, address, length, interrupt, data,
//! working counter), walked in place.

use thiserror::Error;

/// The EtherType of EtherCAT.
pub const ETHERTYPE: u16 = 0x88A4;
/// Ethernet header: destination, source, EtherType.
pub const ETHERNET_HEADER: usize = 14;
/// EtherCAT header: length (11 bits), reserved, type (4 bits; 1 = datagrams).
pub const ECAT_HEADER: usize = 2;
/// Datagram header: command, index, address (4), length and flags (2), interrupt (2).
pub const DATAGRAM_HEADER: usize = 10;
/// The working counter after each datagram's data.
pub const WKC_LEN: usize = 2;

/// A datagram's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cmd {
    /// No operation.
    Nop,
    /// Auto-increment physical read / write / read-write.
    Aprd,
    Apwr,
    Aprw,
    /// Configured-address physical read / write / read-write.
    Fprd,
    Fpwr,
    Fprw,
    /// Broadcast read / write / read-write.
    Brd,
    Bwr,
    Brw,
    /// Logical read / write / read-write.
    Lrd,
    Lwr,
    Lrw,
    /// Auto-increment physical read, multiple write (the addressed one reads, the others
    /// write).
    Armw,
    /// Configured-address physical read, multiple write.
    Frmw,
}

impl Cmd {
    /// The command of a code; `None` for a reserved one.
    pub fn from_code(code: u8) -> Option<Self> {
        use Cmd::*;
        Some(match code {
            0 => Nop,
            1 => Aprd,
            2 => Apwr,
            3 => Aprw,
            4 => Fprd,
            5 => Fpwr,
            6 => Fprw,
            7 => Brd,
            8 => Bwr,
            9 => Brw,
            10 => Lrd,
            11 => Lwr,
            12 => Lrw,
            13 => Armw,
            14 => Frmw,
            _ => return None,
        })
    }

    /// Whether a SubDevice it addresses reads its memory into the datagram.
    pub fn reads(self) -> bool {
        use Cmd::*;
        matches!(self, Aprd | Aprw | Fprd | Fprw | Brd | Brw | Lrd | Lrw | Armw | Frmw)
    }

    /// Whether a SubDevice it addresses writes the datagram into its memory.
    pub fn writes(self) -> bool {
        use Cmd::*;
        matches!(self, Apwr | Aprw | Fpwr | Fprw | Bwr | Brw | Lwr | Lrw)
    }
}

/// Why a frame was not processed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// Shorter than its headers say.
    #[error("frame of {len} bytes is too short for {what}")]
    Short {
        /// The frame's length.
        len: usize,
        /// What did not fit.
        what: &'static str,
    },
    /// Not EtherCAT datagrams (another EtherType or EtherCAT frame type).
    #[error("not an EtherCAT datagram frame ({0})")]
    NotEthercat(String),
}

/// One datagram of a frame, in place.
#[derive(Debug)]
pub struct Datagram<'a> {
    header: &'a mut [u8],
    /// The datagram's data.
    pub data: &'a mut [u8],
    wkc: &'a mut [u8],
}

impl Datagram<'_> {
    /// The command code.
    pub fn code(&self) -> u8 {
        self.header[0]
    }

    /// The command; `None` for a reserved code.
    pub fn cmd(&self) -> Option<Cmd> {
        Cmd::from_code(self.header[0])
    }

    /// The index the MainDevice gave it.
    pub fn index(&self) -> u8 {
        self.header[1]
    }

    /// The address's first word: position (auto-increment) or station address (configured).
    pub fn adp(&self) -> u16 {
        u16::from_le_bytes([self.header[2], self.header[3]])
    }

    /// Sets the position word (each SubDevice increments it as the datagram passes).
    pub fn set_adp(&mut self, adp: u16) {
        self.header[2..4].copy_from_slice(&adp.to_le_bytes());
    }

    /// The address's second word: the physical memory address.
    pub fn ado(&self) -> u16 {
        u16::from_le_bytes([self.header[4], self.header[5]])
    }

    /// The whole address as a logical address.
    pub fn logical(&self) -> u32 {
        u32::from_le_bytes([self.header[2], self.header[3], self.header[4], self.header[5]])
    }

    /// The working counter.
    pub fn wkc(&self) -> u16 {
        u16::from_le_bytes([self.wkc[0], self.wkc[1]])
    }

    /// Sets the working counter.
    pub fn set_wkc(&mut self, wkc: u16) {
        self.wkc.copy_from_slice(&wkc.to_le_bytes());
    }
}

/// The EtherType of an Ethernet frame (no VLAN tag: EtherCAT frames carry none).
pub fn ethertype(frame: &[u8]) -> Option<u16> {
    (frame.len() >= ETHERNET_HEADER).then(|| u16::from_be_bytes([frame[12], frame[13]]))
}

/// The datagrams of an EtherCAT frame (from its Ethernet header on), in order.
pub fn datagrams(frame: &mut [u8]) -> Result<Vec<Datagram<'_>>, FrameError> {
    let len = frame.len();
    match ethertype(frame) {
        Some(ETHERTYPE) => {}
        Some(other) => return Err(FrameError::NotEthercat(format!("EtherType {other:#06x}"))),
        None => return Err(FrameError::Short { len, what: "the Ethernet header" }),
    }
    if len < ETHERNET_HEADER + ECAT_HEADER {
        return Err(FrameError::Short { len, what: "the EtherCAT header" });
    }
    let header = u16::from_le_bytes([frame[ETHERNET_HEADER], frame[ETHERNET_HEADER + 1]]);
    if header >> 12 != 1 {
        return Err(FrameError::NotEthercat(format!("EtherCAT frame type {}", header >> 12)));
    }
    let body_len = usize::from(header & 0x07FF);
    let start = ETHERNET_HEADER + ECAT_HEADER;
    if len < start + body_len {
        return Err(FrameError::Short { len, what: "the length in its EtherCAT header" });
    }
    let mut rest = &mut frame[start..start + body_len];
    let mut out = Vec::new();
    loop {
        if rest.len() < DATAGRAM_HEADER + WKC_LEN {
            return Err(FrameError::Short { len, what: "a datagram header" });
        }
        let flags = u16::from_le_bytes([rest[6], rest[7]]);
        let data_len = usize::from(flags & 0x07FF);
        let more = flags & 0x8000 != 0;
        if rest.len() < DATAGRAM_HEADER + data_len + WKC_LEN {
            return Err(FrameError::Short { len, what: "a datagram's data" });
        }
        let (this, next) = rest.split_at_mut(DATAGRAM_HEADER + data_len + WKC_LEN);
        let (header, tail) = this.split_at_mut(DATAGRAM_HEADER);
        let (data, wkc) = tail.split_at_mut(data_len);
        out.push(Datagram { header, data, wkc });
        rest = next;
        if !more {
            return Ok(out);
        }
    }
}

/// Builds an EtherCAT frame of `datagrams` (command code, address, data), for tests and
/// tools: broadcast destination, `source` as the source address.
pub fn build(source: [u8; 6], datagrams: &[(u8, u32, &[u8])]) -> Vec<u8> {
    let mut frame = vec![0xFF; 6];
    frame.extend_from_slice(&source);
    frame.extend_from_slice(&ETHERTYPE.to_be_bytes());
    let body: usize =
        datagrams.iter().map(|(_, _, data)| DATAGRAM_HEADER + data.len() + WKC_LEN).sum();
    frame.extend_from_slice(&((body as u16 & 0x07FF) | 0x1000).to_le_bytes());
    for (i, (code, address, data)) in datagrams.iter().enumerate() {
        let more = if i + 1 < datagrams.len() { 0x8000 } else { 0 };
        frame.push(*code);
        frame.push(i as u8);
        frame.extend_from_slice(&address.to_le_bytes());
        frame.extend_from_slice(&((data.len() as u16 & 0x07FF) | more).to_le_bytes());
        frame.extend_from_slice(&[0, 0]);
        frame.extend_from_slice(data);
        frame.extend_from_slice(&[0, 0]);
    }
    // Ethernet's minimum frame (without its checksum): 60 bytes.
    if frame.len() < 60 {
        frame.resize(60, 0);
    }
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_are_walked_in_place_and_a_short_frame_is_named() {
        let mut frame = build([1; 6], &[(7, 0x0130_0000, &[0, 0]), (12, 0x0001_0000, &[1, 2, 3])]);
        {
            let mut dgrams = datagrams(&mut frame).unwrap();
            assert_eq!(dgrams.len(), 2);
            assert_eq!(dgrams[0].cmd(), Some(Cmd::Brd));
            assert_eq!(dgrams[0].ado(), 0x0130);
            assert_eq!(dgrams[1].logical(), 0x0001_0000);
            dgrams[1].data[0] = 9;
            dgrams[1].set_wkc(3);
        }
        let dgrams = datagrams(&mut frame).unwrap();
        assert_eq!((dgrams[1].data[0], dgrams[1].wkc()), (9, 3));
        let mut short = frame[..20].to_vec();
        assert!(matches!(datagrams(&mut short), Err(FrameError::Short { .. })));
        let mut ip = frame.clone();
        ip[12..14].copy_from_slice(&0x0800u16.to_be_bytes());
        assert!(matches!(datagrams(&mut ip), Err(FrameError::NotEthercat(_))));
    }
}
