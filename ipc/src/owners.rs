//! Processes as the kernel tells of them in `/proc`: which one holds a network endpoint (a
//! device that one driver owns exclusively, a Net F/T's address, is refused to a second one with
//! the first named), which process started another, and a process's command line.
//!
//! A socket is found by its addresses in `/proc/net/udp` and `/proc/net/udp6`, and its process by
//! the `socket:[inode]` link among `/proc/<pid>/fd/`. Sockets of other users' processes are found
//! only when this process may read their `fd` folders (root, or the same user).

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// A process that holds a socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Owner {
    /// Its process id.
    pub pid: u32,
    /// Its command line, arguments separated by spaces (its `comm` if that cannot be read).
    pub command: String,
}

impl std::fmt::Display for Owner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} ({})", self.pid, self.command)
    }
}

/// One UDP socket of the machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct UdpSocketEntry {
    local: SocketAddr,
    remote: SocketAddr,
    inode: u64,
}

/// The processes other than this one with a UDP socket connected to `remote`.
pub fn udp_connected_to(remote: SocketAddr) -> Vec<Owner> {
    owners_of(udp_sockets().into_iter().filter(|s| same_endpoint(s.remote, remote)))
}

/// The processes other than this one with a UDP socket bound to `local` (its port not 0).
pub fn udp_bound_to(local: SocketAddr) -> Vec<Owner> {
    if local.port() == 0 {
        return Vec::new();
    }
    owners_of(udp_sockets().into_iter().filter(|s| {
        s.local.port() == local.port()
            && (s.local.ip().is_unspecified()
                || local.ip().is_unspecified()
                || same_ip(s.local.ip(), local.ip()))
    }))
}

/// An IPv4 address and its IPv4-mapped IPv6 form are one endpoint.
fn same_endpoint(a: SocketAddr, b: SocketAddr) -> bool {
    a.port() == b.port() && same_ip(a.ip(), b.ip())
}

fn same_ip(a: IpAddr, b: IpAddr) -> bool {
    a.to_canonical() == b.to_canonical()
}

fn udp_sockets() -> Vec<UdpSocketEntry> {
    let mut sockets = Vec::new();
    for table in ["/proc/net/udp", "/proc/net/udp6"] {
        if let Ok(text) = std::fs::read_to_string(table) {
            sockets.extend(text.lines().skip(1).filter_map(parse_line));
        }
    }
    sockets
}

/// One line of `/proc/net/udp{,6}`: `sl local rem st tx:rx tr:when retrnsmt uid timeout inode …`.
fn parse_line(line: &str) -> Option<UdpSocketEntry> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    Some(UdpSocketEntry {
        local: parse_endpoint(fields.get(1)?)?,
        remote: parse_endpoint(fields.get(2)?)?,
        inode: fields.get(9)?.parse().ok()?,
    })
}

/// `0100007F:1F90` (IPv4) or 32 hex digits and a port (IPv6). The kernel prints the address as
/// the 32-bit words it stores, in network byte order, each formatted as a host-order number.
fn parse_endpoint(text: &str) -> Option<SocketAddr> {
    let (address, port) = text.split_once(':')?;
    let port = u16::from_str_radix(port, 16).ok()?;
    let word = |i: usize| -> Option<[u8; 4]> {
        let hex = address.get(i * 8..i * 8 + 8)?;
        Some(u32::from_str_radix(hex, 16).ok()?.to_ne_bytes())
    };
    let ip = match address.len() {
        8 => IpAddr::V4(Ipv4Addr::from(word(0)?)),
        32 => {
            let mut octets = [0u8; 16];
            for i in 0..4 {
                octets[i * 4..i * 4 + 4].copy_from_slice(&word(i)?);
            }
            IpAddr::V6(Ipv6Addr::from(octets))
        }
        _ => return None,
    };
    Some(SocketAddr::new(ip, port))
}

/// The processes other than this one holding any of `sockets`.
fn owners_of(sockets: impl Iterator<Item = UdpSocketEntry>) -> Vec<Owner> {
    let inodes: Vec<u64> = sockets.map(|s| s.inode).filter(|i| *i != 0).collect();
    if inodes.is_empty() {
        return Vec::new();
    }
    let me = std::process::id();
    let mut owners = Vec::new();
    let Ok(processes) = std::fs::read_dir("/proc") else { return owners };
    for process in processes.flatten() {
        let Some(pid) = process.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(fds) = std::fs::read_dir(process.path().join("fd")) else { continue };
        let holds = fds.flatten().any(|fd| {
            std::fs::read_link(fd.path()).ok().is_some_and(|target| {
                let target = target.to_string_lossy();
                target
                    .strip_prefix("socket:[")
                    .and_then(|rest| rest.strip_suffix(']'))
                    .and_then(|inode| inode.parse::<u64>().ok())
                    .is_some_and(|inode| inodes.contains(&inode))
            })
        });
        if holds {
            owners.push(Owner { pid, command: command_of(pid) });
        }
    }
    owners
}

/// The parent of `pid` (the process that started it, or the one that adopted it); `None` if no
/// such process runs.
pub fn parent_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // pid (comm) state ppid …; comm may hold spaces and parentheses: split after the last ')'.
    stat[stat.rfind(')')? + 1..].split_whitespace().nth(1)?.parse().ok()
}

/// The command line of `pid`, arguments separated by spaces (its `comm` if that cannot be read).
pub fn command_of(pid: u32) -> String {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let words: Vec<String> = cmdline
        .split(|b| *b == 0)
        .filter(|w| !w.is_empty())
        .map(|w| String::from_utf8_lossy(w).into_owned())
        .collect();
    if words.is_empty() {
        std::fs::read_to_string(format!("/proc/{pid}/comm"))
            .map(|c| c.trim().to_owned())
            .unwrap_or_else(|_| "unknown".to_owned())
    } else {
        words.join(" ")
    }
}

#[cfg(test)]
mod tests {
    use std::net::UdpSocket;
    use std::process::{Command, Stdio};

    use super::*;

    #[test]
    fn kernel_endpoints_are_read_in_network_order() {
        assert_eq!(
            parse_endpoint("0100007F:BB80"),
            Some(SocketAddr::from(([127, 0, 0, 1], 48000)))
        );
        assert_eq!(
            parse_endpoint("00000000000000000000000001000000:0035"),
            Some("[::1]:53".parse().unwrap())
        );
        assert_eq!(
            parse_endpoint("0000000000000000FFFF00000100007F:0035"),
            Some("[::ffff:127.0.0.1]:53".parse().unwrap())
        );
        assert_eq!(parse_endpoint("0100007F"), None);
        assert_eq!(parse_endpoint("01007F:0035"), None);
        let line = "  123: 0100007F:A1B2 0100007F:C350 01 00000000:00000000 00:00000000 00000000 \
                    0        0 98765 2 0000000000000000 0";
        assert_eq!(
            parse_line(line),
            Some(UdpSocketEntry {
                local: SocketAddr::from(([127, 0, 0, 1], 0xA1B2)),
                remote: SocketAddr::from(([127, 0, 0, 1], 50000)),
                inode: 98765,
            })
        );
    }

    #[test]
    fn the_process_holding_a_connected_or_bound_socket_is_named_and_this_one_is_not() {
        // A socket of this process: never its own owner.
        let mine = UdpSocket::bind("127.0.0.1:0").unwrap();
        let target = mine.local_addr().unwrap();
        assert!(udp_bound_to(target).is_empty());

        // Another process connected to `target` and bound to a port of its own.
        let script = format!(
            "import socket,sys\ns=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n\
             s.bind(('127.0.0.1',0))\ns.connect(('127.0.0.1',{}))\n\
             print(s.getsockname()[1],flush=True)\nsys.stdin.read()\n",
            target.port()
        );
        let Ok(mut child) = Command::new("python3")
            .args(["-c", &script])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
        else {
            panic!("python3 is needed for this test (it plays the other process)");
        };
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(child.stdout.as_mut().unwrap()),
            &mut line,
        )
        .unwrap();
        let port: u16 = line.trim().parse().unwrap();
        let connected = udp_connected_to(target);
        let bound = udp_bound_to(SocketAddr::from(([0, 0, 0, 0], port)));
        drop(child.stdin.take());
        child.wait().unwrap();
        assert_eq!(connected.len(), 1, "{connected:?}");
        assert_eq!(connected[0].pid, child.id());
        assert!(connected[0].command.contains("python3 -c"), "{connected:?}");
        assert_eq!(bound, connected);
        assert!(udp_connected_to(target).is_empty(), "gone with its process");
        assert!(udp_bound_to(SocketAddr::from(([127, 0, 0, 1], 0))).is_empty(), "port 0: any");
    }

    #[test]
    fn a_child_names_its_parent() {
        let mut child = Command::new("cat").stdin(Stdio::piped()).spawn().unwrap();
        assert_eq!(parent_of(child.id()), Some(std::process::id()));
        assert_eq!(command_of(child.id()), "cat");
        drop(child.stdin.take());
        child.wait().unwrap();
        assert_eq!(parent_of(child.id()), None);
    }
}
