//! The bytes' way to the vehicle: a UDP socket (`udpin`: the vehicle's address learned
//! from its datagrams; `udpout`: a known address) or a serial port (the `serialport`
//! crate without libudev). One thread receives, any thread may send.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::sync::Mutex;
use std::time::Duration;

use crossvs_config::mavlink::Connection;

/// The largest datagram read.
pub const MAX_DATAGRAM: usize = 65_536;

/// An open transport.
pub enum Transport {
    /// A UDP socket.
    Udp {
        /// The socket.
        socket: UdpSocket,
        /// Where datagrams go (`udpout`: fixed; `udpin`: the latest sender of valid
        /// frames, see [`Transport::heard_from`]).
        peer: Mutex<Option<SocketAddr>>,
        /// The peer follows the vehicle's address (`udpin`).
        learn: bool,
    },
    /// A serial port: one handle reads, a clone writes.
    Serial {
        /// The reading handle.
        reader: Mutex<Box<dyn serialport::SerialPort>>,
        /// The writing handle.
        writer: Mutex<Box<dyn serialport::SerialPort>>,
    },
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Udp {
                socket,
                peer,
                learn,
            } => f
                .debug_struct("Udp")
                .field("local", &socket.local_addr().ok())
                .field("peer", &*peer.lock().unwrap_or_else(|p| p.into_inner()))
                .field("learn", learn)
                .finish(),
            Self::Serial { .. } => f.write_str("Serial"),
        }
    }
}

/// What a receive brought.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Received {
    /// One whole datagram of this many bytes, from this address.
    Datagram(usize, SocketAddr),
    /// This many bytes of a stream.
    Chunk(usize),
    /// Nothing before the timeout.
    Nothing,
}

impl Transport {
    /// Opens `connection` (`udpout` binds `0.0.0.0:0`, or `127.0.0.1:0` for a loopback
    /// vehicle).
    pub fn open(connection: &Connection) -> std::io::Result<Self> {
        match connection {
            Connection::UdpIn(addr) => Ok(Self::Udp {
                socket: UdpSocket::bind(addr)?,
                peer: Mutex::new(None),
                learn: true,
            }),
            Connection::UdpOut(addr) => {
                let local: SocketAddr = if addr.ip().is_loopback() {
                    "127.0.0.1:0".parse().expect("an address")
                } else {
                    "0.0.0.0:0".parse().expect("an address")
                };
                Ok(Self::Udp {
                    socket: UdpSocket::bind(local)?,
                    peer: Mutex::new(Some(*addr)),
                    learn: false,
                })
            }
            Connection::Serial { device, baud } => {
                let port = serialport::new(device.as_str(), *baud)
                    .timeout(Duration::from_millis(5))
                    .open()
                    .map_err(std::io::Error::from)?;
                let writer = port.try_clone().map_err(std::io::Error::from)?;
                Ok(Self::Serial {
                    reader: Mutex::new(port),
                    writer: Mutex::new(writer),
                })
            }
        }
    }

    /// The local address (UDP).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Self::Udp { socket, .. } => socket.local_addr().ok(),
            Self::Serial { .. } => None,
        }
    }

    /// The vehicle's address (UDP), once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        match self {
            Self::Udp { peer, .. } => *peer.lock().unwrap_or_else(|p| p.into_inner()),
            Self::Serial { .. } => None,
        }
    }

    /// A datagram from `from` carried valid frames from the vehicle: with `udpin`, replies
    /// go there from now on (garbage or a stranger's datagram never moves the peer).
    pub fn heard_from(&self, from: SocketAddr) {
        if let Self::Udp {
            peer, learn: true, ..
        } = self
        {
            *peer.lock().unwrap_or_else(|p| p.into_inner()) = Some(from);
        }
    }

    /// Sends `bytes`; false when the vehicle's address is not known yet (`udpin`).
    pub fn send(&self, bytes: &[u8]) -> std::io::Result<bool> {
        match self {
            Self::Udp { socket, peer, .. } => {
                let to = *peer.lock().unwrap_or_else(|p| p.into_inner());
                match to {
                    Some(to) => socket.send_to(bytes, to).map(|_| true),
                    None => Ok(false),
                }
            }
            Self::Serial { writer, .. } => {
                let mut w = writer.lock().unwrap_or_else(|p| p.into_inner());
                w.write_all(bytes).map(|_| true)
            }
        }
    }

    /// Receives into `buf` for at most `timeout`.
    pub fn recv(&self, buf: &mut [u8], timeout: Duration) -> std::io::Result<Received> {
        match self {
            Self::Udp { socket, .. } => {
                socket.set_read_timeout(Some(timeout.max(Duration::from_micros(100))))?;
                match socket.recv_from(buf) {
                    Ok((n, from)) => Ok(Received::Datagram(n, from)),
                    Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                        Ok(Received::Nothing)
                    }
                    Err(e) => Err(e),
                }
            }
            Self::Serial { reader, .. } => {
                let mut r = reader.lock().unwrap_or_else(|p| p.into_inner());
                r.set_timeout(timeout).map_err(std::io::Error::from)?;
                match r.read(buf) {
                    Ok(0) => Ok(Received::Nothing),
                    Ok(n) => Ok(Received::Chunk(n)),
                    Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                        Ok(Received::Nothing)
                    }
                    Err(e) => Err(e),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn udpin_learns_its_peer_from_valid_frames_and_udpout_knows_it() {
        let vin = Transport::open(&Connection::UdpIn("127.0.0.1:0".parse().unwrap())).unwrap();
        assert!(!vin.send(b"x").unwrap(), "no peer yet");
        let addr = vin.local_addr().unwrap();
        let out = Transport::open(&Connection::UdpOut(addr)).unwrap();
        assert!(out.send(b"hello").unwrap());
        let mut buf = [0u8; 64];
        let from = out.local_addr().unwrap();
        assert_eq!(
            vin.recv(&mut buf, Duration::from_secs(2)).unwrap(),
            Received::Datagram(5, from)
        );
        assert_eq!(vin.peer(), None, "only valid frames move the peer");
        vin.heard_from(from);
        assert_eq!(vin.peer(), Some(from));
        assert!(vin.send(b"back").unwrap());
        assert_eq!(
            out.recv(&mut buf, Duration::from_secs(2)).unwrap(),
            Received::Datagram(4, addr)
        );
        assert_eq!(&buf[..4], b"back");
        assert_eq!(
            out.recv(&mut buf, Duration::from_millis(5)).unwrap(),
            Received::Nothing
        );
    }

    #[test]
    fn a_missing_serial_port_is_an_error() {
        let c = Connection::Serial {
            device: "/dev/crossvs-no-such-port".into(),
            baud: 57_600,
        };
        assert!(Transport::open(&c).is_err());
    }
}
