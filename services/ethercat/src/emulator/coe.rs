//! The mailbox of an emulated SubDevice and CANopen over EtherCAT in it: SDO uploads and
//! downloads, expedited and normal, answered from the drive's object dictionary
//! (ETG.1000.6 §5.6). Complete access and segmented transfers are refused with an abort, as
//! the SubDevice's SII says it does not support them.

use super::od::abort;

/// The mailbox header: length, address, channel and priority, type and counter.
pub const MAILBOX_HEADER: usize = 6;
/// Mailbox type of CoE.
pub const MAILBOX_COE: u8 = 0x03;
/// Mailbox type of a mailbox error reply.
pub const MAILBOX_ERROR: u8 = 0x00;
/// CoE service: SDO request.
pub const COE_SDO_REQUEST: u16 = 2;
/// CoE service: SDO response.
pub const COE_SDO_RESPONSE: u16 = 3;

/// Mailbox error detail: the protocol is not supported.
pub const MBXERR_UNSUPPORTED_PROTOCOL: u16 = 0x0002;
/// Mailbox error detail: the header is not valid.
pub const MBXERR_INVALID_HEADER: u16 = 0x0005;
/// Mailbox error detail: the data is too short.
pub const MBXERR_SIZE_TOO_SHORT: u16 = 0x0006;

/// What answers SDO transfers: the drive.
pub trait SdoServer {
    /// An upload: the entry's bytes, or an abort code.
    fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, u32>;
    /// A download: stored, or an abort code.
    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32>;
}

/// The SubDevice's side of the mailbox: its counter for the replies it sends.
#[derive(Debug, Clone, Default)]
pub struct Mailbox {
    counter: u8,
}

impl Mailbox {
    /// Answers one mailbox request (the whole write mailbox, as the MainDevice wrote it): the
    /// reply to put in the read mailbox, or `None` when the request wants none.
    pub fn answer(&mut self, request: &[u8], server: &mut impl SdoServer) -> Option<Vec<u8>> {
        if request.len() < MAILBOX_HEADER {
            return Some(self.error(MBXERR_SIZE_TOO_SHORT));
        }
        let length = usize::from(u16::from_le_bytes([request[0], request[1]]));
        let kind = request[5] & 0x0F;
        let Some(body) = request.get(MAILBOX_HEADER..MAILBOX_HEADER + length) else {
            return Some(self.error(MBXERR_INVALID_HEADER));
        };
        if kind != MAILBOX_COE {
            return Some(self.error(MBXERR_UNSUPPORTED_PROTOCOL));
        }
        if body.len() < 2 + 8 {
            return Some(self.error(MBXERR_SIZE_TOO_SHORT));
        }
        let service = u16::from_le_bytes([body[0], body[1]]) >> 12;
        if service != COE_SDO_REQUEST {
            return Some(self.error(MBXERR_UNSUPPORTED_PROTOCOL));
        }
        let sdo = &body[2..];
        let command = sdo[0];
        let index = u16::from_le_bytes([sdo[1], sdo[2]]);
        let sub = sdo[3];
        let complete_access = command & 0x10 != 0;
        let reply = match command >> 5 {
            // Download initiate.
            1 if complete_access => Err(abort::UNSUPPORTED_ACCESS),
            1 => {
                let expedited = command & 0x02 != 0;
                let sized = command & 0x01 != 0;
                let data: &[u8] = if expedited {
                    let unused = if sized { usize::from((command >> 2) & 0x03) } else { 0 };
                    &sdo[4..8 - unused]
                } else {
                    let size = u32::from_le_bytes([sdo[4], sdo[5], sdo[6], sdo[7]]) as usize;
                    match sdo.get(8..8 + size) {
                        Some(data) => data,
                        // More than one mailbox: a segmented download, not supported.
                        None => return Some(self.abort(index, sub, abort::UNSUPPORTED_ACCESS)),
                    }
                };
                server.download(index, sub, data).map(|()| {
                    let mut out = vec![0x60];
                    out.extend_from_slice(&index.to_le_bytes());
                    out.push(sub);
                    out.extend_from_slice(&[0; 4]);
                    out
                })
            }
            // Upload initiate.
            2 if complete_access => Err(abort::UNSUPPORTED_ACCESS),
            2 => server.upload(index, sub).map(|data| {
                let mut out = Vec::with_capacity(8 + data.len());
                if data.len() <= 4 {
                    let unused = (4 - data.len()) as u8;
                    out.push(0x40 | (unused << 2) | 0x03);
                    out.extend_from_slice(&index.to_le_bytes());
                    out.push(sub);
                    out.extend_from_slice(&data);
                    out.resize(8, 0);
                } else {
                    out.push(0x41);
                    out.extend_from_slice(&index.to_le_bytes());
                    out.push(sub);
                    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
                    out.extend_from_slice(&data);
                }
                out
            }),
            // The client aborts: nothing to answer.
            4 => return None,
            // Segments (download 0, upload 3) and anything else.
            _ => Err(abort::COMMAND_UNKNOWN),
        };
        Some(match reply {
            Ok(sdo) => self.coe(COE_SDO_RESPONSE, &sdo),
            Err(code) => self.abort(index, sub, code),
        })
    }

    fn next_counter(&mut self) -> u8 {
        self.counter = if self.counter >= 7 { 1 } else { self.counter + 1 };
        self.counter
    }

    fn frame(&mut self, kind: u8, body: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAILBOX_HEADER + body.len());
        out.extend_from_slice(&(body.len() as u16).to_le_bytes());
        out.extend_from_slice(&[0, 0, 0]);
        let counter = self.next_counter();
        out.push(kind | (counter << 4));
        out.extend_from_slice(body);
        out
    }

    fn coe(&mut self, service: u16, sdo: &[u8]) -> Vec<u8> {
        let mut body = (service << 12).to_le_bytes().to_vec();
        body.extend_from_slice(sdo);
        self.frame(MAILBOX_COE, &body)
    }

    fn abort(&mut self, index: u16, sub: u8, code: u32) -> Vec<u8> {
        let mut sdo = vec![0x80];
        sdo.extend_from_slice(&index.to_le_bytes());
        sdo.push(sub);
        sdo.extend_from_slice(&code.to_le_bytes());
        self.coe(COE_SDO_REQUEST, &sdo)
    }

    fn error(&mut self, detail: u16) -> Vec<u8> {
        let mut body = 0x0001u16.to_le_bytes().to_vec();
        body.extend_from_slice(&detail.to_le_bytes());
        self.frame(MAILBOX_ERROR, &body)
    }
}

/// A CoE SDO request in a mailbox (for tests and tools): an upload, or an expedited download
/// of at most 4 bytes, or a normal one of more.
pub fn sdo_request(counter: u8, index: u16, sub: u8, download: Option<&[u8]>) -> Vec<u8> {
    let mut sdo = Vec::new();
    match download {
        None => {
            sdo.push(0x40);
            sdo.extend_from_slice(&index.to_le_bytes());
            sdo.push(sub);
            sdo.extend_from_slice(&[0; 4]);
        }
        Some(data) if data.len() <= 4 => {
            let unused = (4 - data.len()) as u8;
            sdo.push(0x20 | (unused << 2) | 0x03);
            sdo.extend_from_slice(&index.to_le_bytes());
            sdo.push(sub);
            sdo.extend_from_slice(data);
            sdo.resize(8, 0);
        }
        Some(data) => {
            sdo.push(0x21);
            sdo.extend_from_slice(&index.to_le_bytes());
            sdo.push(sub);
            sdo.extend_from_slice(&(data.len() as u32).to_le_bytes());
            sdo.extend_from_slice(data);
        }
    }
    let mut body = (COE_SDO_REQUEST << 12).to_le_bytes().to_vec();
    body.extend_from_slice(&sdo);
    let mut out = (body.len() as u16).to_le_bytes().to_vec();
    out.extend_from_slice(&[0, 0, 0, MAILBOX_COE | ((counter & 7) << 4)]);
    out.extend_from_slice(&body);
    out
}

/// What a reply in the read mailbox says: the uploaded data, a download's acknowledgement
/// (empty data), or an abort code.
pub fn sdo_reply(reply: &[u8]) -> Result<Vec<u8>, u32> {
    let body = reply.get(MAILBOX_HEADER + 2..).ok_or(abort::COMMAND_UNKNOWN)?;
    let command = *body.first().ok_or(abort::COMMAND_UNKNOWN)?;
    let word =
        |at: usize| body.get(at..at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    match command {
        0x80 => Err(word(4).unwrap_or(abort::COMMAND_UNKNOWN)),
        0x60 => Ok(Vec::new()),
        c if c & 0xE3 == 0x43 => {
            let unused = usize::from((c >> 2) & 0x03);
            Ok(body[4..8 - unused].to_vec())
        }
        0x41 => {
            let size = word(4).unwrap_or(0) as usize;
            Ok(body.get(8..8 + size).ok_or(abort::LENGTH_MISMATCH)?.to_vec())
        }
        _ => Err(abort::COMMAND_UNKNOWN),
    }
}

#[cfg(test)]
mod tests {
    use super::super::od::{Access, DataType, Dictionary};
    use super::*;

    struct Od(Dictionary);

    impl SdoServer for Od {
        fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
            self.0.upload(index, sub)
        }
        fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
            self.0.check_download(index, sub, data, true)?;
            self.0.set(index, sub, data);
            Ok(())
        }
    }

    fn server() -> Od {
        let mut od = Dictionary::default();
        od.insert(0x1008, 0, DataType::Str, Access::Ro, b"sandcell emulated servo drive");
        od.insert(0x6060, 0, DataType::I8, Access::Rw, &[0]);
        od.insert(0x6076, 0, DataType::U32, Access::Rw, &1270u32.to_le_bytes());
        Od(od)
    }

    #[test]
    fn expedited_and_normal_transfers_and_aborts_round_trip() {
        let mut od = server();
        let mut mailbox = Mailbox::default();
        let mut ask = |request: Vec<u8>| sdo_reply(&mailbox.answer(&request, &mut od).unwrap());
        assert_eq!(ask(sdo_request(1, 0x6076, 0, None)), Ok(1270u32.to_le_bytes().to_vec()));
        assert_eq!(ask(sdo_request(2, 0x6060, 0, Some(&[10]))), Ok(vec![]));
        assert_eq!(ask(sdo_request(3, 0x6060, 0, None)), Ok(vec![10]));
        assert_eq!(
            ask(sdo_request(4, 0x1008, 0, None)),
            Ok(b"sandcell emulated servo drive".to_vec())
        );
        assert_eq!(
            ask(sdo_request(5, 0x6076, 0, Some(&[1, 2, 3, 4, 5]))),
            Err(abort::LENGTH_MISMATCH)
        );
        assert_eq!(ask(sdo_request(6, 0x1008, 0, Some(b"x"))), Err(abort::READ_ONLY));
        assert_eq!(ask(sdo_request(7, 0x7000, 0, None)), Err(abort::NO_OBJECT));
        let mut complete = sdo_request(1, 0x6060, 0, None);
        complete[MAILBOX_HEADER + 2] |= 0x10;
        assert_eq!(ask(complete), Err(abort::UNSUPPORTED_ACCESS));
    }

    #[test]
    fn replies_count_one_to_seven_and_another_protocol_gets_a_mailbox_error() {
        let mut od = server();
        let mut mailbox = Mailbox::default();
        let counters: Vec<u8> = (0..9)
            .map(|_| mailbox.answer(&sdo_request(1, 0x6060, 0, None), &mut od).unwrap()[5] >> 4)
            .collect();
        assert_eq!(counters, [1, 2, 3, 4, 5, 6, 7, 1, 2]);
        let mut foe = sdo_request(1, 0x6060, 0, None);
        foe[5] = (foe[5] & 0xF0) | 0x04;
        let reply = mailbox.answer(&foe, &mut od).unwrap();
        assert_eq!(reply[5] & 0x0F, MAILBOX_ERROR);
        assert_eq!(u16::from_le_bytes([reply[8], reply[9]]), MBXERR_UNSUPPORTED_PROTOCOL);
        assert_eq!(mailbox.answer(&[1, 0], &mut od).unwrap()[5] & 0x0F, MAILBOX_ERROR);
    }
}
