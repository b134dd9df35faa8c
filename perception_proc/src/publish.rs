//! Publishing [`KeypointFrame`]s on iceoryx2 (`crossvs/keypoints`), latest wins.
//!
//! The service is opened or created with `shm_schemas::keypoints_service`'s settings, the
//! ones every process uses: safe overflow on (a full subscriber buffer drops its *oldest*
//! frame, the publisher never blocks), a subscriber buffer of one frame, and a history of
//! one frame so a late subscriber starts from the newest frame. The publisher itself never
//! waits: when a subscriber's buffer is full and the service does not overflow, the frame is
//! discarded for that subscriber.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shm_schemas::KeypointFrame;

use crossvs_clock::monotonic_ns;

/// Why publishing failed.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The service name is not a valid iceoryx2 name.
    #[error("invalid iceoryx2 service name {0:?}")]
    BadName(String),
    /// iceoryx2 failed (node, service, port or send).
    #[error("iceoryx2 {stage} failed: {reason}")]
    Iceoryx2 {
        /// What was being done.
        stage: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
}

fn ipc_err(stage: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> PublishError {
    move |e| PublishError::Iceoryx2 {
        stage,
        reason: format!("{e:?}"),
    }
}

/// Sets iceoryx2's log level from `IOX2_LOG_LEVEL`, defaulting to errors only (iceoryx2
/// otherwise warns at every start that it found no config file).
pub fn quiet_iceoryx2_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Counters of a publisher.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PublishStats {
    /// Frames sent.
    pub published: u64,
    /// Frames sent while no subscriber was connected (delivered to nobody).
    pub unheard: u64,
}

/// A publisher of keypoint frames.
pub struct KeypointPublisher {
    // Field order matters: ports drop before the service, the service before the node.
    publisher: Publisher<ipc::Service, KeypointFrame, ()>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        KeypointFrame,
        (),
    >,
    _node: Node<ipc::Service>,
    sequence: u64,
    stats: PublishStats,
}

impl std::fmt::Debug for KeypointPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeypointPublisher")
            .field("sequence", &self.sequence)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl KeypointPublisher {
    /// Opens (or creates) the service `service_name` and a publisher on it.
    pub fn new(service_name: &str) -> Result<Self, PublishError> {
        quiet_iceoryx2_logs();
        let name: ServiceName = service_name
            .try_into()
            .map_err(|_| PublishError::BadName(service_name.to_string()))?;
        let node_name: NodeName = "crossvs-perception"
            .try_into()
            .map_err(|e| ipc_err("node name")(&e))?;
        // The binary handles SIGINT/SIGTERM itself (to print its counters).
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("node creation")(&e))?;
        // A perception process killed earlier leaves its publisher behind; free its slot.
        let _ = node.try_cleanup_dead_nodes();
        let service = shm_schemas::keypoints_service::open_or_create(&node, &name)
            .map_err(|e| ipc_err("service open")(&e))?;
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err("publisher creation")(&e))?;
        Ok(Self {
            publisher,
            _service: service,
            _node: node,
            sequence: 0,
            stats: PublishStats::default(),
        })
    }

    /// Sends `frame` with the next sequence number and the current time as its publish time;
    /// returns the sequence number used.
    pub fn publish(&mut self, mut frame: KeypointFrame) -> Result<u64, PublishError> {
        frame.sequence = self.sequence;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err("loan")(&e))?;
        frame.publish_time_ns = monotonic_ns().max(frame.capture_time_ns);
        let sample = sample.write_payload(frame);
        let receivers = sample.send().map_err(|e| ipc_err("send")(&e))?;
        self.stats.published += 1;
        if receivers == 0 {
            self.stats.unheard += 1;
        }
        self.sequence += 1;
        Ok(frame.sequence)
    }

    /// Connects subscribers that appeared since the last send (sending does this too).
    pub fn update_connections(&self) -> Result<(), PublishError> {
        self.publisher
            .update_connections()
            .map_err(|e| ipc_err("update connections")(&e))
    }

    /// Subscribers currently connected to the service.
    pub fn subscriber_count(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self._service.dynamic_config().number_of_subscribers()
    }

    /// Waits until at least one subscriber is connected; false when `timeout` passed first.
    /// (A frame published before the subscriber exists is lost to it, apart from the
    /// service's history.)
    pub fn wait_for_subscribers(&self, timeout: std::time::Duration) -> bool {
        let start = std::time::Instant::now();
        loop {
            if self.subscriber_count() > 0 {
                let _ = self.update_connections();
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> PublishStats {
        self.stats
    }
}
