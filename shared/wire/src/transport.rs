//! The links frames travel on: a UDP socket (one frame per datagram) or a serial-like byte
//! stream (a UART or USB-CDC tty, or a pseudo-terminal). Non-blocking; the caller sleeps in
//! [`poll_readable`] on the link's fd together with its other wake-ups.

use crate::WireError;
use std::fs::File;
use std::io::{Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::{AsRawFd, FromRawFd, RawFd};
use std::time::Duration;

/// What a send did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sent {
    All,
    /// The link's transmit buffer is full (or the peer is absent): the frame was not sent.
    Dropped,
    /// A stream took part of the frame and then nothing for 50 ms: the receiver gets a
    /// truncated frame (and finds the next one by its magic).
    Cut,
}

/// Receive buffer asked for a UDP link: 2 s of sensor frames at 2 kHz (each datagram costs
/// ~1 KiB of buffer in the kernel), so a host stall does not drop frames. The default
/// (~208 KiB) held ~0.1 s, and a loaded VM stalls longer than that.
const UDP_RCVBUF_BYTES: libc::c_int = 4 << 20;

pub enum Link {
    /// One frame per datagram, sent to `peer`. `host_drops`: datagrams the kernel dropped
    /// because this socket's receive buffer was full (SO_RXQ_OVFL), as last reported.
    Udp {
        socket: UdpSocket,
        peer: SocketAddr,
        host_drops: u32,
    },
    /// A byte stream.
    Stream { file: File },
}

impl Link {
    /// Bind `listen` and send to `peer`.
    pub fn udp(listen: &str, peer: &str) -> Result<Link, WireError> {
        let peer: SocketAddr = peer
            .parse()
            .map_err(|e| WireError::Config(format!("udp peer address {peer:?}: {e}")))?;
        let socket = UdpSocket::bind(listen)
            .map_err(|e| WireError::Io(format!("bind udp {listen}: {e}")))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| WireError::Io(format!("udp {listen}: non-blocking: {e}")))?;
        let fd = socket.as_raw_fd();
        // FORCE passes net.core.rmem_max where we may (CAP_NET_ADMIN); else the capped size.
        if setsockopt_int(fd, libc::SO_RCVBUFFORCE, UDP_RCVBUF_BYTES).is_err() {
            setsockopt_int(fd, libc::SO_RCVBUF, UDP_RCVBUF_BYTES)
                .map_err(|e| WireError::Io(format!("udp {listen}: SO_RCVBUF: {e}")))?;
        }
        setsockopt_int(fd, libc::SO_RXQ_OVFL, 1)
            .map_err(|e| WireError::Io(format!("udp {listen}: SO_RXQ_OVFL: {e}")))?;
        Ok(Link::Udp {
            socket,
            peer,
            host_drops: 0,
        })
    }

    /// Frames this host dropped before reading them (a UDP receive buffer that overflowed
    /// while the reader was stalled): lost on the host, not on the link. 0 for a stream (a
    /// tty's buffer holds the writer back instead).
    pub fn host_drops(&self) -> u64 {
        match self {
            Link::Udp { host_drops, .. } => u64::from(*host_drops),
            Link::Stream { .. } => 0,
        }
    }

    /// Open a tty (UART, USB-CDC or a pty slave) raw, 8N1, at `baud`.
    pub fn serial(path: &str, baud: u32) -> Result<Link, WireError> {
        let speed = baud_constant(baud).ok_or_else(|| {
            WireError::Config(format!(
                "baud {baud}: not a standard rate (9600 … 4000000, e.g. 3000000)"
            ))
        })?;
        let c = std::ffi::CString::new(path)
            .map_err(|_| WireError::Config(format!("serial device {path:?}: contains NUL")))?;
        // SAFETY: open on a NUL-terminated path we own; the fd is owned by the File below.
        let fd = unsafe {
            libc::open(
                c.as_ptr(),
                libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK | libc::O_CLOEXEC,
            )
        };
        if fd < 0 {
            return Err(WireError::Io(format!(
                "open serial device {path}: {}",
                std::io::Error::last_os_error()
            )));
        }
        // SAFETY: fd was just opened and is owned by nobody else.
        let file = unsafe { File::from_raw_fd(fd) };
        set_raw(fd, Some(speed))
            .map_err(|e| WireError::Io(format!("serial device {path}: termios: {e}")))?;
        Ok(Link::Stream { file })
    }

    /// The fd to poll.
    pub fn fd(&self) -> RawFd {
        match self {
            Link::Udp { socket, .. } => socket.as_raw_fd(),
            Link::Stream { file } => file.as_raw_fd(),
        }
    }

    pub fn is_stream(&self) -> bool {
        matches!(self, Link::Stream { .. })
    }

    /// Send one frame without blocking.
    pub fn send(&mut self, frame: &[u8]) -> Result<Sent, WireError> {
        let r = match self {
            Link::Udp { socket, peer, .. } => socket.send_to(frame, *peer).map(|n| {
                if n == frame.len() {
                    Sent::All
                } else {
                    Sent::Dropped
                }
            }),
            Link::Stream { file } => write_all_nonblocking(file, frame),
        };
        match r {
            Ok(sent) => Ok(sent),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(Sent::Dropped)
            }
            Err(e) => Err(WireError::Io(format!("send: {e}"))),
        }
    }

    /// Receive what is there without blocking: one datagram (UDP) or the bytes available
    /// (stream). `Ok(None)`: nothing now.
    pub fn recv(&mut self, buf: &mut [u8]) -> Result<Option<usize>, WireError> {
        let r = match self {
            Link::Udp {
                socket, host_drops, ..
            } => recv_counting_drops(socket.as_raw_fd(), buf, host_drops),
            Link::Stream { file } => file.read(buf),
        };
        match r {
            Ok(n) => Ok(Some(n)),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::Interrupted
                        | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(WireError::Io(format!("receive: {e}"))),
        }
    }
}

fn setsockopt_int(fd: RawFd, opt: libc::c_int, v: libc::c_int) -> std::io::Result<()> {
    // SAFETY: setsockopt on our socket with a c_int that lives across the call.
    let r = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            opt,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// One datagram into `buf`; the kernel's running count of datagrams this socket dropped
/// (SO_RXQ_OVFL, sent with each datagram once enabled) goes to `drops`.
fn recv_counting_drops(fd: RawFd, buf: &mut [u8], drops: &mut u32) -> std::io::Result<usize> {
    // Room for one u32 control message, aligned as cmsghdr requires.
    let mut control = [0u64; 8];
    let mut iov = libc::iovec {
        iov_base: buf.as_mut_ptr().cast(),
        iov_len: buf.len(),
    };
    // SAFETY: msghdr zeroed, then pointed at the iovec and control buffer above, which outlive
    // the call; the CMSG_* walk stays inside msg_controllen as the kernel filled it.
    unsafe {
        let mut msg: libc::msghdr = std::mem::zeroed();
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.as_mut_ptr().cast();
        msg.msg_controllen = std::mem::size_of_val(&control) as _;
        let n = libc::recvmsg(fd, &mut msg, libc::MSG_DONTWAIT);
        if n < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SO_RXQ_OVFL {
                *drops = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast::<u32>());
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
        Ok(n as usize)
    }
}

/// Write a whole frame to a non-blocking stream, or nothing if its buffer cannot take it
/// (a frame half-written would be a truncated frame for the receiver); a frame begun but not
/// finished within 50 ms is cut.
fn write_all_nonblocking(file: &mut File, frame: &[u8]) -> std::io::Result<Sent> {
    let mut done = 0;
    let mut spins = 0;
    while done < frame.len() {
        match file.write(&frame[done..]) {
            Ok(0) if done == 0 => return Ok(Sent::Dropped),
            Ok(0) => return Ok(Sent::Cut),
            Ok(n) => done += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if done == 0 {
                    return Ok(Sent::Dropped);
                }
                // Part of the frame is out: finish it (the buffer drains at line rate).
                spins += 1;
                if spins > 1000 {
                    return Ok(Sent::Cut);
                }
                std::thread::sleep(Duration::from_micros(50));
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(Sent::All)
}

/// Raw mode (no echo, no line discipline, 8N1, reads return what is there) and a speed.
pub fn set_raw(fd: RawFd, speed: Option<libc::speed_t>) -> std::io::Result<()> {
    // SAFETY: termios calls on an fd we hold, writing into a struct we own.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut t);
        t.c_cflag |= libc::CLOCAL | libc::CREAD;
        t.c_cc[libc::VMIN] = 0;
        t.c_cc[libc::VTIME] = 0;
        if let Some(s) = speed {
            libc::cfsetispeed(&mut t, s);
            libc::cfsetospeed(&mut t, s);
        }
        if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

fn baud_constant(baud: u32) -> Option<libc::speed_t> {
    Some(match baud {
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        230400 => libc::B230400,
        460800 => libc::B460800,
        921600 => libc::B921600,
        1000000 => libc::B1000000,
        1500000 => libc::B1500000,
        2000000 => libc::B2000000,
        3000000 => libc::B3000000,
        4000000 => libc::B4000000,
        _ => return None,
    })
}

/// A pseudo-terminal pair: the master end (the emulated device side) and the slave's path
/// (what the bridge opens as its serial device).
pub struct Pty {
    pub master: File,
    /// Kept open so the pty does not hang up while no host has the slave open (the device
    /// side then sees EIO on every read).
    _slave: File,
    pub slave_path: String,
}

impl Pty {
    pub fn open() -> Result<Pty, WireError> {
        let (mut m, mut s): (libc::c_int, libc::c_int) = (-1, -1);
        let mut name = [0 as libc::c_char; 256];
        // SAFETY: openpty writes two fds and a NUL-terminated name into buffers we own (256
        // bytes is above the kernel's pts name length).
        let r = unsafe {
            libc::openpty(
                &mut m,
                &mut s,
                name.as_mut_ptr(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        if r != 0 {
            return Err(WireError::Io(format!(
                "openpty: {}",
                std::io::Error::last_os_error()
            )));
        }
        // SAFETY: both fds were just created for us.
        let (master, slave) = unsafe { (File::from_raw_fd(m), File::from_raw_fd(s)) };
        // SAFETY: openpty NUL-terminated the name.
        let slave_path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
            .to_string_lossy()
            .into_owned();
        set_raw(s, None).map_err(|e| WireError::Io(format!("pty raw mode: {e}")))?;
        // SAFETY: fcntl on our fd.
        unsafe {
            let fl = libc::fcntl(m, libc::F_GETFL);
            libc::fcntl(m, libc::F_SETFL, fl | libc::O_NONBLOCK);
            libc::fcntl(m, libc::F_SETFD, libc::FD_CLOEXEC);
            libc::fcntl(s, libc::F_SETFD, libc::FD_CLOEXEC);
        }
        Ok(Pty {
            master,
            _slave: slave,
            slave_path,
        })
    }

    /// The master end as a stream link (the device side).
    pub fn into_link(self) -> (Link, File, String) {
        (
            Link::Stream { file: self.master },
            self._slave,
            self.slave_path,
        )
    }
}

/// Sleep until one of `fds` is readable or `timeout` passed; returns which are readable.
/// EINTR (a signal) returns with none readable.
pub fn poll_readable<const N: usize>(
    fds: [RawFd; N],
    timeout: Duration,
) -> Result<[bool; N], WireError> {
    let mut p: [libc::pollfd; N] = std::array::from_fn(|i| libc::pollfd {
        fd: fds[i],
        events: libc::POLLIN,
        revents: 0,
    });
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: ppoll on an array of pollfd we own, with a timespec we own and no sigmask.
    let r = unsafe { libc::ppoll(p.as_mut_ptr(), N as libc::nfds_t, &ts, std::ptr::null()) };
    if r < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            return Ok([false; N]);
        }
        return Err(WireError::Io(format!("poll: {e}")));
    }
    // A hung-up or failed fd counts as readable: the read reports what happened.
    Ok(std::array::from_fn(|i| {
        p[i].revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0
    }))
}
