//! The reference flight log replayed on a Cortex-M7: the log's recorded inputs, tick by
//! tick, through `firmware_core` built for bare metal, every output's bits compared with
//! the log's. Reports over semihosting and exits non-zero at the first difference (or
//! when the setup or the vectors are wrong). Run by `scripts/check-cross.sh` under
//! qemu-system-arm (`-machine mps2-an500 -cpu cortex-m7`).
#![no_std]
#![no_main]

use core::panic::PanicInfo;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use crossvs_tick_record::{first_difference, CoreOutputs, Ticks, RECORD_SIZE};
use firmware_core::category::{KeypointSet, CAR};
use firmware_core::servo::{Servo, TickInput};

/// The log's setup, generated from it (tests/data/README.md).
#[allow(clippy::all)]
mod setup {
    use firmware_core::bundle::BundleConfig;
    use firmware_core::camera::{CameraIntrinsics, Distortion};
    use firmware_core::category::KeypointSet;
    use firmware_core::geometry::Pose;
    use firmware_core::nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
    use firmware_core::pbvs::{GainSchedule, VelocityLimits};
    use firmware_core::pnp::{PnpConfig, RobustLoss};
    use firmware_core::reconstruction::ReconstructionConfig;
    use firmware_core::servo::{ControlMode, DesiredView, ServoConfig};
    use firmware_core::triangulation::TriangulationConfig;

    include!("../../../../tests/data/reference_setup.rs");
}

static TICKS: &[u8] = include_bytes!("../../../../tests/data/reference.ticks");

fn fail() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    // `exit` returns only without a debugger or emulator to stop the core.
    loop {
        core::hint::spin_loop();
    }
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    hprintln!("m7-replay: panic: {}", info);
    fail()
}

#[entry]
fn main() -> ! {
    hprintln!(
        "m7-replay: core {} (log recorded by {}, core {})",
        firmware_core::CORE_ID,
        setup::LOG_BUILD_ID,
        setup::LOG_CORE_ID
    );
    if setup::LOG_CORE_ID != firmware_core::CORE_ID {
        hprintln!(
            "m7-replay: note: the log was recorded by core {}, this is core {}: \
             firmware_core's code differs, so its outputs may too",
            setup::LOG_CORE_ID,
            firmware_core::CORE_ID
        );
    }
    if setup::RECORD_SIZE != RECORD_SIZE {
        hprintln!(
            "m7-replay: the vectors' records are {} bytes, this decoder reads {}",
            setup::RECORD_SIZE,
            RECORD_SIZE
        );
        fail()
    }
    let ticks = match Ticks::new(TICKS) {
        Ok(t) => t,
        Err(e) => {
            hprintln!("m7-replay: bad ticks file: {:?}", e);
            fail()
        }
    };
    let model: KeypointSet = setup::source_model();
    let mut servo = match Servo::new(setup::config(), &CAR, &model, &setup::desired()) {
        Ok(s) => s,
        Err(e) => {
            hprintln!("m7-replay: the log's config: {}", e);
            fail()
        }
    };
    let mut n = 0u64;
    let last = (ticks.len() as u64).saturating_sub(1);
    for mut t in ticks.iter() {
        if cfg!(feature = "negative-control") && t.tick == last {
            let v = &mut t.outputs.command.linear_m_s[0];
            *v = f64::from_bits(v.to_bits() ^ 1);
        }
        if t.tick != n {
            hprintln!("m7-replay: record {} is tick {}: ticks missing", n, t.tick);
            fail()
        }
        let out = servo.tick(&TickInput {
            now_ns: t.now_ns,
            frame: (t.has_frame == 1).then_some(&t.frame),
            vehicle: &t.vehicle,
        });
        if let Some(d) = first_difference(&t.outputs, &CoreOutputs::from_tick_output(&out)) {
            hprintln!(
                "m7-replay: DIVERGED at tick {}: {} logged {} replayed {}",
                t.tick,
                d.name,
                d.logged,
                d.replayed
            );
            fail()
        }
        n += 1;
    }
    hprintln!(
        "m7-replay: {} of {} ticks replayed, outputs bit-identical",
        n,
        ticks.len()
    );
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        core::hint::spin_loop();
    }
}
