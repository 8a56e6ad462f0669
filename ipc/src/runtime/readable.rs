//! Waiting for a socket to be readable with a timeout kept to the microsecond (`ppoll`): a
//! socket's own receive timeout is rounded up to the kernel's tick (4 ms here), longer than a
//! driver's silence limit or a fieldbus exchange's timeout.

use core::time::Duration;
use std::os::fd::AsFd;
use std::os::fd::AsRawFd;

/// Waits until `socket` has data (or its peer closed it) or `timeout` passes: true if readable.
/// A signal ends the wait early (false), so that a loop sees a shutdown request at once; a
/// caller with a deadline waits again for the time left.
pub fn wait_readable(socket: &impl AsFd, timeout: Duration) -> std::io::Result<bool> {
    let fd = socket.as_fd().as_raw_fd();
    let mut poll = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    let spec = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd for the duration of the call, a valid timespec, no signal mask.
    let ready = unsafe { libc::ppoll(&mut poll, 1, &spec, core::ptr::null()) };
    if ready < 0 {
        let error = std::io::Error::last_os_error();
        return if error.kind() == std::io::ErrorKind::Interrupted {
            Ok(false)
        } else {
            Err(error)
        };
    }
    Ok(ready > 0)
}
