//! The three transports behind one [`Link`] trait: UDP and Unix datagram sockets (busy-polled
//! or blocking) and iceoryx2 publish-subscribe, and the busy-polling receive.

use super::*;

/// One side of a ping-pong channel: send a frame, poll for one without blocking.
pub trait Link {
    /// Sends one frame.
    fn send(&mut self, frame: &KeypointFrame) -> Result<(), IpcError>;
    /// Returns a received frame, or `None` when none arrived (a polling link returns at
    /// once, a blocking one after a short timeout).
    fn try_recv(&mut self) -> Result<Option<KeypointFrame>, IpcError>;
    /// True when `try_recv` blocks in the kernel.
    fn blocking(&self) -> bool {
        false
    }
}

/// A connected, non-blocking UDP socket.
pub struct UdpLink {
    socket: UdpSocket,
    blocking: bool,
    buf: [u8; FRAME_BYTES + 1],
    out: [u8; FRAME_BYTES],
}

impl UdpLink {
    pub(super) fn bind(blocking: bool) -> Result<Self, IpcError> {
        let socket = UdpSocket::bind("127.0.0.1:0").map_err(io_err("binding a UDP socket"))?;
        if blocking {
            socket
                .set_read_timeout(Some(BLOCKING_POLL))
                .map_err(io_err("setting a UDP socket's timeout"))?;
        } else {
            socket
                .set_nonblocking(true)
                .map_err(io_err("making a UDP socket non-blocking"))?;
        }
        Ok(Self {
            socket,
            blocking,
            buf: [0; FRAME_BYTES + 1],
            out: [0; FRAME_BYTES],
        })
    }
    pub(super) fn endpoint(&self) -> Result<String, IpcError> {
        Ok(self
            .socket
            .local_addr()
            .map_err(io_err("reading a UDP socket's address"))?
            .to_string())
    }
    pub(super) fn connect(&self, peer: &str) -> Result<(), IpcError> {
        let addr: SocketAddr = peer
            .parse()
            .map_err(|_| IpcError::Peer(format!("bad UDP endpoint {peer:?}")))?;
        self.socket
            .connect(addr)
            .map_err(io_err("connecting a UDP socket"))
    }
}

impl Link for UdpLink {
    fn send(&mut self, frame: &KeypointFrame) -> Result<(), IpcError> {
        wire::encode(frame, &mut self.out);
        self.socket
            .send(&self.out)
            .map_err(io_err("sending a UDP datagram"))?;
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<KeypointFrame>, IpcError> {
        match self.socket.recv(&mut self.buf) {
            Ok(n) => Ok(Some(wire::decode(&self.buf[..n])?)),
            Err(e) if nothing_yet(&e) => Ok(None),
            Err(e) => Err(io_err("receiving a UDP datagram")(e)),
        }
    }
    fn blocking(&self) -> bool {
        self.blocking
    }
}

/// A connected, non-blocking Unix domain datagram socket; removes its file when dropped.
pub struct UdsLink {
    socket: UnixDatagram,
    blocking: bool,
    path: PathBuf,
    buf: [u8; FRAME_BYTES + 1],
    out: [u8; FRAME_BYTES],
}

impl UdsLink {
    pub(super) fn bind(path: PathBuf, blocking: bool) -> Result<Self, IpcError> {
        let _ = std::fs::remove_file(&path);
        let socket = UnixDatagram::bind(&path).map_err(io_err("binding a Unix socket"))?;
        if blocking {
            socket
                .set_read_timeout(Some(BLOCKING_POLL))
                .map_err(io_err("setting a Unix socket's timeout"))?;
        } else {
            socket
                .set_nonblocking(true)
                .map_err(io_err("making a Unix socket non-blocking"))?;
        }
        Ok(Self {
            socket,
            blocking,
            path,
            buf: [0; FRAME_BYTES + 1],
            out: [0; FRAME_BYTES],
        })
    }
    pub(super) fn connect(&self, peer: &Path) -> Result<(), IpcError> {
        self.socket
            .connect(peer)
            .map_err(io_err("connecting a Unix socket"))
    }
}

impl Drop for UdsLink {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl Link for UdsLink {
    fn send(&mut self, frame: &KeypointFrame) -> Result<(), IpcError> {
        wire::encode(frame, &mut self.out);
        self.socket
            .send(&self.out)
            .map_err(io_err("sending on a Unix socket"))?;
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<KeypointFrame>, IpcError> {
        match self.socket.recv(&mut self.buf) {
            Ok(n) => Ok(Some(wire::decode(&self.buf[..n])?)),
            Err(e) if nothing_yet(&e) => Ok(None),
            Err(e) => Err(io_err("receiving on a Unix socket")(e)),
        }
    }
    fn blocking(&self) -> bool {
        self.blocking
    }
}

/// An iceoryx2 publisher on one service and a subscriber on another (same node).
pub struct IceoryxLink {
    publisher: Publisher<ipc::Service, KeypointFrame, ()>,
    subscriber: Subscriber<ipc::Service, KeypointFrame, ()>,
    // Dropped last: ports before their node.
    _node: Node<ipc::Service>,
}

impl IceoryxLink {
    /// Publishes on `<prefix>/<send>` and subscribes to `<prefix>/<receive>`.
    pub(super) fn open(prefix: &str, send: &str, receive: &str) -> Result<Self, IpcError> {
        let node = NodeBuilder::new()
            .create::<ipc::Service>()
            .map_err(iox_err("creating a node"))?;
        let service = |suffix: &str| -> Result<_, IpcError> {
            let name: ServiceName = format!("{prefix}/{suffix}")
                .as_str()
                .try_into()
                .map_err(iox_err("service name"))?;
            node.service_builder(&name)
                .publish_subscribe::<KeypointFrame>()
                .open_or_create()
                .map_err(iox_err("opening a service"))
        };
        let publisher = service(send)?
            .publisher_builder()
            .create()
            .map_err(iox_err("creating a publisher"))?;
        let subscriber = service(receive)?
            .subscriber_builder()
            .create()
            .map_err(iox_err("creating a subscriber"))?;
        Ok(Self {
            publisher,
            subscriber,
            _node: node,
        })
    }
}

impl Link for IceoryxLink {
    fn send(&mut self, frame: &KeypointFrame) -> Result<(), IpcError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(iox_err("loaning a sample"))?;
        sample
            .write_payload(*frame)
            .send()
            .map_err(iox_err("sending a sample"))?;
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<KeypointFrame>, IpcError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(iox_err("receiving a sample"))?
            .map(|s| *s))
    }
}

/// One of the three links, dispatched without a trait object.
pub enum AnyLink {
    /// iceoryx2 (boxed: the ports are large).
    Iceoryx2(Box<IceoryxLink>),
    /// UDP loopback.
    Udp(UdpLink),
    /// Unix domain datagram socket.
    Uds(UdsLink),
}

impl Link for AnyLink {
    #[inline]
    fn send(&mut self, frame: &KeypointFrame) -> Result<(), IpcError> {
        match self {
            AnyLink::Iceoryx2(l) => l.send(frame),
            AnyLink::Udp(l) => l.send(frame),
            AnyLink::Uds(l) => l.send(frame),
        }
    }
    #[inline]
    fn try_recv(&mut self) -> Result<Option<KeypointFrame>, IpcError> {
        match self {
            AnyLink::Iceoryx2(l) => l.try_recv(),
            AnyLink::Udp(l) => l.try_recv(),
            AnyLink::Uds(l) => l.try_recv(),
        }
    }
    fn blocking(&self) -> bool {
        match self {
            AnyLink::Iceoryx2(_) => false,
            AnyLink::Udp(l) => l.blocking,
            AnyLink::Uds(l) => l.blocking,
        }
    }
}

/// Polls `link` until a frame arrives or `timeout` passes.
pub fn spin_recv<L: Link + ?Sized>(
    link: &mut L,
    timeout: Duration,
    context: &'static str,
) -> Result<KeypointFrame, IpcError> {
    let deadline = monotonic_ns().saturating_add(timeout.as_nanos() as u64);
    // Read the clock only now and then when polling: the poll loop itself stays tight.
    let check_every = if link.blocking() { 1 } else { 4096 };
    let mut polls: u32 = 0;
    loop {
        if let Some(f) = link.try_recv()? {
            return Ok(f);
        }
        polls = polls.wrapping_add(1);
        if polls % check_every == 0 && monotonic_ns() > deadline {
            return Err(IpcError::Timeout(timeout, context));
        }
        std::hint::spin_loop();
    }
}
