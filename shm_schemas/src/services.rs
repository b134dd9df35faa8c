//! The iceoryx2 service names, and the settings every process creates and opens the
//! camera frame and keypoint services with ([`frames_service`], [`keypoints_service`]),
//! applied by one generic set-up.

#[cfg(feature = "iceoryx2")]
use iceoryx2::{
    prelude::{ipc, Node, ServiceName, ZeroCopySend},
    service::{
        builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
        port_factory::publish_subscribe::PortFactory,
    },
};

#[cfg(feature = "iceoryx2")]
use crate::ShmMessage;

/// iceoryx2 service carrying [`KeypointFrame`](crate::KeypointFrame)s from perception to
/// the servo.
pub const KEYPOINTS_SERVICE: &str = "crossvs/keypoints";
/// iceoryx2 service carrying [`Telemetry`](crate::Telemetry) from the servo.
pub const TELEMETRY_SERVICE: &str = "crossvs/telemetry";
/// iceoryx2 service carrying the simulated vehicle's true pose
/// ([`GroundTruthPose`](crate::GroundTruthPose)).
pub const GROUND_TRUTH_SERVICE: &str = "crossvs/sim/ground_truth";
/// iceoryx2 service carrying [`VelocityCommand`](crate::VelocityCommand)s to a simulated vehicle.
pub const VELOCITY_COMMAND_SERVICE: &str = "crossvs/velocity_command";
/// iceoryx2 service carrying [`VehicleState`](crate::VehicleState)s from a simulated vehicle.
pub const VEHICLE_STATE_SERVICE: &str = "crossvs/vehicle_state";
/// iceoryx2 service carrying [`CameraFrame`](crate::CameraFrame)s (camera images) to perception.
pub const FRAMES_SERVICE: &str = "crossvs/frames";

/// The publish-subscribe settings of one service: the constants of its module.
#[cfg(feature = "iceoryx2")]
struct Settings {
    /// A full subscriber buffer drops its oldest sample instead of blocking the publisher.
    safe_overflow: bool,
    /// Samples a subscriber holds unread.
    subscriber_buffer: usize,
    /// Samples a newly connected subscriber receives from the past.
    history: usize,
    /// Subscribers the service admits.
    max_subscribers: usize,
    /// Publishers the service admits.
    max_publishers: usize,
}

/// The publish-subscribe service `name` carrying `T` with `settings`, opened as it exists
/// or created: the one set-up behind every service module's `open_or_create`.
#[cfg(feature = "iceoryx2")]
fn open_or_create<T: ShmMessage + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
    settings: Settings,
) -> Result<PortFactory<ipc::Service, T, ()>, PublishSubscribeOpenOrCreateError> {
    node.service_builder(name)
        .publish_subscribe::<T>()
        .enable_safe_overflow(settings.safe_overflow)
        .subscriber_max_buffer_size(settings.subscriber_buffer)
        .history_size(settings.history)
        .max_subscribers(settings.max_subscribers)
        .max_publishers(settings.max_publishers)
        .open_or_create()
}

/// Defines a service module's public `open_or_create` for the payload `$payload` (with the
/// given docs): the generic `open_or_create` with the module's constants (`SAFE_OVERFLOW`,
/// `SUBSCRIBER_BUFFER`, `HISTORY`, `MAX_SUBSCRIBERS`, `MAX_PUBLISHERS`) as its `Settings`.
/// Invoked inside the module, where those names resolve.
macro_rules! open_or_create_with_these_settings {
    ($(#[doc = $doc:literal])* $payload:ty) => {
        $(#[doc = $doc])*
        #[cfg(feature = "iceoryx2")]
        pub fn open_or_create(
            node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
            name: &iceoryx2::prelude::ServiceName,
        ) -> Result<
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<
                iceoryx2::prelude::ipc::Service,
                $payload,
                (),
            >,
            iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
        > {
            super::open_or_create(
                node,
                name,
                super::Settings {
                    safe_overflow: SAFE_OVERFLOW,
                    subscriber_buffer: SUBSCRIBER_BUFFER,
                    history: HISTORY,
                    max_subscribers: MAX_SUBSCRIBERS,
                    max_publishers: MAX_PUBLISHERS,
                },
            )
        }
    };
}

/// The iceoryx2 settings of [`FRAMES_SERVICE`], used by whichever process creates it (the
/// renderer or perception) and asked for by the other when it opens it. Plain numbers: a
/// frame is 1.2 MB, so every slot costs shared memory.
pub mod frames_service {
    /// Frames a subscriber holds unread; the service overflows safely, so a slow reader
    /// gets the newest frame (latest wins).
    pub const SUBSCRIBER_BUFFER: usize = 1;
    /// Frames a newly connected subscriber receives from the past.
    pub const HISTORY: usize = 1;
    /// Subscribers the service admits.
    pub const MAX_SUBSCRIBERS: usize = 4;
    /// Publishers the service admits.
    pub const MAX_PUBLISHERS: usize = 1;
    /// A full subscriber buffer drops its oldest frame; the publisher never blocks.
    pub const SAFE_OVERFLOW: bool = true;

    open_or_create_with_these_settings! {
        /// The frame service `name` with these settings, opened as it exists or created: the
        /// one way the renderer and perception reach it.
        crate::CameraFrame
    }
}

/// The keypoint service (`<prefix>/keypoints`, [`KeypointFrame`](crate::KeypointFrame)): one
/// set of settings whichever process creates it (perception's publisher, the servo's
/// subscriber, the synthetic camera, a test), so its behaviour does not depend on which
/// starts first.
pub mod keypoints_service {
    /// Frames a subscriber holds unread; the service overflows safely, so a slow reader
    /// gets the newest frame (latest wins).
    pub const SUBSCRIBER_BUFFER: usize = 1;
    /// Frames a newly connected subscriber receives from the past (the newest).
    pub const HISTORY: usize = 1;
    /// Subscribers the service admits (the servo, monitors, recorders).
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Publishers the service admits (a perception process and its restart).
    pub const MAX_PUBLISHERS: usize = 2;
    /// A full subscriber buffer drops its oldest frame; the publisher never blocks.
    pub const SAFE_OVERFLOW: bool = true;

    open_or_create_with_these_settings! {
        /// The keypoint service `name` with these settings, opened as it exists or created:
        /// the one way every process reaches it.
        crate::KeypointFrame
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    // `static_config` and `name` are the port factory trait's.
    #[cfg(feature = "iceoryx2")]
    use iceoryx2::prelude::PortFactory as _;

    #[test]
    fn the_services_keep_their_names_and_settings() {
        assert_eq!(KEYPOINTS_SERVICE, "crossvs/keypoints");
        assert_eq!(TELEMETRY_SERVICE, "crossvs/telemetry");
        assert_eq!(GROUND_TRUTH_SERVICE, "crossvs/sim/ground_truth");
        assert_eq!(VELOCITY_COMMAND_SERVICE, "crossvs/velocity_command");
        assert_eq!(VEHICLE_STATE_SERVICE, "crossvs/vehicle_state");
        assert_eq!(FRAMES_SERVICE, "crossvs/frames");
        use frames_service as f;
        use keypoints_service as k;
        let buffers_and_history = [
            f::SUBSCRIBER_BUFFER,
            f::HISTORY,
            k::SUBSCRIBER_BUFFER,
            k::HISTORY,
        ];
        assert_eq!(buffers_and_history, [1; 4]);
        assert_eq!((f::MAX_SUBSCRIBERS, f::MAX_PUBLISHERS), (4, 1));
        assert_eq!((k::MAX_SUBSCRIBERS, k::MAX_PUBLISHERS), (8, 2));
        assert_eq!((f::SAFE_OVERFLOW, k::SAFE_OVERFLOW), (true, true));
    }

    /// What a service was created with: buffer, history, subscribers, publishers, safe
    /// overflow.
    #[cfg(feature = "iceoryx2")]
    fn settings_of<T: ShmMessage + ZeroCopySend>(
        factory: &PortFactory<ipc::Service, T, ()>,
    ) -> (usize, usize, usize, usize, bool) {
        let c = factory.static_config();
        (
            c.subscriber_max_buffer_size(),
            c.history_size(),
            c.max_subscribers(),
            c.max_publishers(),
            c.has_safe_overflow(),
        )
    }

    #[cfg(feature = "iceoryx2")]
    #[test]
    fn each_service_is_created_with_the_settings_of_its_module() {
        extern crate std;
        let node = iceoryx2::prelude::NodeBuilder::new()
            .create::<ipc::Service>()
            .unwrap();
        let name = |service: &str| -> ServiceName {
            let name = std::format!("crossvs-shm-schemas-{}/{service}", std::process::id());
            name.as_str().try_into().unwrap()
        };
        let frames = frames_service::open_or_create(&node, &name("frames")).unwrap();
        assert_eq!(settings_of(&frames), (1, 1, 4, 1, true));
        let keypoints = keypoints_service::open_or_create(&node, &name("keypoints")).unwrap();
        assert_eq!(settings_of(&keypoints), (1, 1, 8, 2, true));
        // opening an existing service gives the same one
        let again = keypoints_service::open_or_create(&node, &name("keypoints")).unwrap();
        assert_eq!(again.name(), keypoints.name());
    }
}
