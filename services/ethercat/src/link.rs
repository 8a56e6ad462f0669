//! A raw Ethernet link for EtherCAT frames on one network interface (an `AF_PACKET` socket
//! bound to the interface and to EtherType 0x88A4): what the emulated segment answers on.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

use thiserror::Error;

use crate::frame::ETHERTYPE;

/// Why a link could not be opened.
#[derive(Debug, Error)]
pub enum LinkError {
    /// No interface of that name.
    #[error("network interface {0:?} not found: name one of `ip link` (the EtherCAT port)")]
    NoInterface(String),
    /// The socket could not be made or bound.
    #[error(
        "raw socket on {interface:?}: {source} (EtherCAT needs CAP_NET_RAW: run as root or grant it)"
    )]
    Socket {
        /// The interface.
        interface: String,
        /// The system's error.
        source: io::Error,
    },
}

/// A raw link on one interface.
#[derive(Debug)]
pub struct RawLink {
    fd: OwnedFd,
    interface: String,
}

impl RawLink {
    /// Opens the link on `interface`.
    pub fn open(interface: &str) -> Result<Self, LinkError> {
        let name = std::ffi::CString::new(interface)
            .map_err(|_| LinkError::NoInterface(interface.to_owned()))?;
        // SAFETY: a NUL-terminated name.
        let index = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if index == 0 {
            return Err(LinkError::NoInterface(interface.to_owned()));
        }
        let socket_error = |source| LinkError::Socket { interface: interface.to_owned(), source };
        let protocol = ETHERTYPE.to_be();
        // SAFETY: plain syscall; the descriptor is owned at once.
        let raw = unsafe {
            libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_CLOEXEC, i32::from(protocol))
        };
        if raw < 0 {
            return Err(socket_error(io::Error::last_os_error()));
        }
        // SAFETY: `raw` is a new descriptor nothing else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        // SAFETY: an all-zero sockaddr_ll is valid; the fields set below make it an address.
        let mut address: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        address.sll_family = libc::AF_PACKET as u16;
        address.sll_protocol = protocol;
        address.sll_ifindex = index as i32;
        // SAFETY: the address is a sockaddr_ll of the size given.
        let bound = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                (&raw const address).cast::<libc::sockaddr>(),
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if bound != 0 {
            return Err(socket_error(io::Error::last_os_error()));
        }
        Ok(Self { fd, interface: interface.to_owned() })
    }

    /// The socket, for waiting on it beside other descriptors.
    pub fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        use std::os::fd::AsFd;
        self.fd.as_fd()
    }

    /// The interface's name.
    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// Sends one frame (from its Ethernet header on). On a link that is down (or going down)
    /// the frame is lost, as on a cut cable: not an error.
    pub fn send(&self, frame: &[u8]) -> io::Result<()> {
        // SAFETY: the buffer is valid for its length.
        let sent =
            unsafe { libc::send(self.fd.as_raw_fd(), frame.as_ptr().cast(), frame.len(), 0) };
        if sent < 0 {
            let error = io::Error::last_os_error();
            // A link that is down, or a device queue that is full (ENOBUFS while the link
            // goes down): the frame is lost on the wire, as on a cut cable.
            if link_down(&error) || error.raw_os_error() == Some(libc::ENOBUFS) {
                return Ok(());
            }
            return Err(error);
        }
        Ok(())
    }

    /// Receives one frame that came in on the interface (not one this host sent), waiting at
    /// most `timeout`: its length in `buffer`, or `None` when none came (a link that is down
    /// brings none).
    pub fn receive(&self, buffer: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let mut poll =
                libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
            let ms = left.as_millis().min(i32::MAX as u128) as i32;
            // SAFETY: one valid pollfd.
            let ready = unsafe { libc::poll(&raw mut poll, 1, ms) };
            if ready < 0 {
                let error = io::Error::last_os_error();
                if error.kind() == io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(error);
            }
            if ready == 0 {
                return Ok(None);
            }
            if poll.revents & libc::POLLERR != 0 {
                // The pending error of a link that went down: taken, and the wait goes on.
                match self.take_error() {
                    Some(error) if link_down(&error) => {
                        std::thread::sleep(left.min(Duration::from_millis(1)));
                        continue;
                    }
                    Some(error) => return Err(error),
                    None => {}
                }
            }
            // SAFETY: zeroed sockaddr_ll is valid; recvfrom fills at most its size.
            let mut from: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
            let mut from_len = std::mem::size_of::<libc::sockaddr_ll>() as u32;
            // SAFETY: the buffer and the address are valid for the lengths given.
            let n = unsafe {
                libc::recvfrom(
                    self.fd.as_raw_fd(),
                    buffer.as_mut_ptr().cast(),
                    buffer.len(),
                    libc::MSG_DONTWAIT,
                    (&raw mut from).cast::<libc::sockaddr>(),
                    &raw mut from_len,
                )
            };
            if n < 0 {
                let error = io::Error::last_os_error();
                if matches!(error.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted)
                    || link_down(&error)
                {
                    continue;
                }
                return Err(error);
            }
            // What this host sent comes back to its own packet sockets: not a frame for us.
            if from.sll_pkttype == libc::PACKET_OUTGOING {
                continue;
            }
            return Ok(Some(n as usize));
        }
    }

    /// The socket's pending error (SO_ERROR), if any.
    fn take_error(&self) -> Option<io::Error> {
        let mut code: libc::c_int = 0;
        let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
        // SAFETY: an int and its size.
        let got = unsafe {
            libc::getsockopt(
                self.fd.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_ERROR,
                (&raw mut code).cast(),
                &raw mut len,
            )
        };
        (got == 0 && code != 0).then(|| io::Error::from_raw_os_error(code))
    }
}

/// Whether an error says the interface is down (its cable cut, its link set down).
fn link_down(error: &io::Error) -> bool {
    matches!(error.raw_os_error(), Some(libc::ENETDOWN | libc::ENXIO | libc::ENODEV))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_interface_is_named() {
        let error = RawLink::open("sc-none-such0").unwrap_err();
        assert!(
            matches!(&error, LinkError::NoInterface(name) if name == "sc-none-such0"),
            "{error}"
        );
        assert!(error.to_string().contains("ip link"), "{error}");
    }
}
