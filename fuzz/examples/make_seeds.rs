//! Writes the seed corpora (`fuzz/seeds/<target>/`) from what the code itself emits: the
//! emulator's and the controller's datagrams, a handshake, a short closed loop of the
//! simulated quadcopter through the servo host (its keypoint frames and vehicle states,
//! and its flight log), the repository's config and scenario files. Deterministic: run it
//! again and the files come out the same (see `fuzz/README.md`).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use crossvs_bebop::emu::{Drone, ModelParams};
use crossvs_bebop::handshake::{ConnectRequest, ConnectResponse, STATUS_BUSY};
use crossvs_bebop::message::{Message, Pcmd};
use crossvs_bebop::session::{encode_timespec, Role, Session};
use crossvs_config::desired::{
    DesiredKeypoint as DesiredKeypointJson, DesiredKeypoints as DesiredKeypointsJson,
    DESIRED_FORMAT,
};
use crossvs_fuzz::{
    encode_steps, fixed_config, fixed_header, fresh_servo, FixedLink, Step, START_NS,
};
use crossvs_servo::flightlog::McapLogWriter;
use crossvs_servo_host::{ServoHost, TickTiming};
use crossvs_tick_record::{TickRecord, RECORD_SIZE};
use crossvs_world::scenario::load_scenario;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::keypoint_flags;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("seeds")
        .join(target);
    std::fs::create_dir_all(&dir).expect("seed folder");
    std::fs::write(dir.join(name), bytes).expect("seed file");
}

fn copy_files(target: &str, folder: &str) {
    let mut files: Vec<_> = std::fs::read_dir(root().join(folder))
        .expect("folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    for f in files {
        let name = f.file_name().expect("name").to_string_lossy().into_owned();
        write(target, &name, &std::fs::read(&f).expect("read"));
    }
}

fn push(dgs: &mut Vec<(&'static str, Vec<u8>)>, name: &'static str, dg: &mut Vec<u8>) {
    if !dg.is_empty() {
        dgs.push((name, std::mem::take(dg)));
    }
}

/// Datagrams both ends of a session exchange: the controller's commands, the emulated
/// drone's states and navdata, the acknowledgements and a ping and its pong.
fn datagrams() -> Vec<(&'static str, Vec<u8>)> {
    let mut controller = Session::new(Role::Controller);
    let mut drone = Session::new(Role::Drone);
    let mut emu = Drone::new(ModelParams::default(), [0.0; 3], 0.0, 87.0);
    let mut out = Vec::new();
    let mut dgs = Vec::new();
    let now = 1_000_000_000;
    controller
        .send_message(now, &Message::CurrentDate("2026-05-16".into()), &mut out)
        .expect("send");
    push(&mut dgs, "c2d_date", &mut out);
    controller
        .send_message(now, &Message::AllStates, &mut out)
        .expect("send");
    controller
        .send_message(
            now,
            &Message::Pcmd(Pcmd {
                flag: 1,
                roll: -12,
                pitch: 30,
                yaw: 5,
                gaz: -7,
                timestamp_and_seq: 0x0102_0304,
            }),
            &mut out,
        )
        .expect("send");
    push(&mut dgs, "c2d_pcmd", &mut out);
    let mut reply = Vec::new();
    let mut events = Vec::new();
    // The drone answers the first command: an acknowledgement.
    drone.receive(now, &dgs[0].1, &mut reply, &mut events);
    push(&mut dgs, "d2c_ack", &mut reply);
    emu.handle(&Message::TakeOff);
    for _ in 0..50 {
        emu.step(0.02);
    }
    for m in emu.all_settings().iter().take(4) {
        drone.send_message(now, m, &mut out).expect("send");
    }
    push(&mut dgs, "d2c_settings", &mut out);
    for m in emu.navdata() {
        drone.send_message(now, &m, &mut out).expect("send");
    }
    push(&mut dgs, "d2c_navdata", &mut out);
    for m in emu.take_events() {
        drone.send_message(now, &m, &mut out).expect("send");
    }
    push(&mut dgs, "d2c_events", &mut out);
    let mut ping = Vec::new();
    crossvs_bebop::frame::encode_frame(
        &mut ping,
        crossvs_bebop::frame::FrameType::Data,
        crossvs_bebop::frame::buffer::PING,
        0,
        &encode_timespec(now),
    )
    .expect("frame");
    controller.receive(now + 1, &ping, &mut reply, &mut events);
    dgs.push(("ping", ping));
    push(&mut dgs, "pong", &mut reply);
    dgs
}

/// A short closed loop: the fixed configuration's core in the servo host, the simulated
/// quadcopter of a repository scenario, its keypoint camera on the target car.
fn closed_loop(ticks: u64) -> (Vec<Step>, Vec<TickRecord>) {
    let scenario =
        load_scenario(&root().join("targets/processes/sim/scenarios/front_to_back_4dof.toml"))
            .expect("scenario");
    let mut vehicle = scenario.vehicle;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut host = ServoHost::new(fresh_servo());
    let mut link = FixedLink::new(fixed_config());
    let period_ns = 20_000_000;
    let mut steps = Vec::new();
    let mut records = Vec::new();
    for tick in 0..ticks {
        let now = START_NS + tick * period_ns;
        let state = vehicle.state(now);
        let frame = (tick % 2 == 0).then(|| {
            scenario.camera.observe(
                &vehicle.world_from_camera(),
                &scenario.target,
                &mut rng,
                tick / 2,
                now - 20_000_000,
                now,
            )
        });
        if let Some(f) = &frame {
            host.offer_frame(f);
        }
        link.vehicle = state;
        let record = host.tick(now, &mut link, &TickTiming::default());
        steps.push(Step {
            dt_us: if tick == 0 { 0 } else { 20_000 },
            restamp: false,
            frame,
            vehicle: Some(state),
        });
        vehicle
            .apply(&record.outputs.command, period_ns as f64 * 1e-9)
            .expect("the core's command applies");
        records.push(record);
    }
    (steps, records)
}

fn log_bytes(records: &[TickRecord]) -> Vec<u8> {
    let path = Path::new("seed.mcap");
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), path, &fixed_header()).expect("writer");
    for r in records {
        w.write(r).expect("write");
    }
    w.finish().expect("finish").0.into_inner()
}

fn main() {
    let dgs = datagrams();
    for (name, dg) in &dgs {
        write("arsdk_frame", name, dg);
    }
    let mut all = Vec::new();
    for (_, dg) in &dgs {
        all.extend_from_slice(&(dg.len() as u16).to_le_bytes());
        all.extend_from_slice(dg);
    }
    write("arsdk_session", "exchange", &all);

    write(
        "handshake_json",
        "request",
        &ConnectRequest::new(43210, "crossvs").to_bytes(),
    );
    write(
        "handshake_json",
        "request_lenient",
        br#"{"d2c_port": "43210", "controller_type": "computer", "controller_name": "x",}"#,
    );
    write(
        "handshake_json",
        "response",
        &ConnectResponse::new(0, 54321).to_bytes(),
    );
    write(
        "handshake_json",
        "response_busy",
        &ConnectResponse::new(STATUS_BUSY, 54321).to_bytes(),
    );

    let (steps, records) = closed_loop(8);
    write("shm_tick", "closed_loop", &encode_steps(&steps));
    let restamped: Vec<Step> = steps
        .iter()
        .take(4)
        .map(|s| Step {
            restamp: true,
            ..*s
        })
        .collect();
    write("shm_tick", "restamped", &encode_steps(&restamped));

    // One tick: the header's layout and schemas are most of a log's first kilobytes.
    let log = log_bytes(&records[..1]);
    write("flightlog_read", "one_tick.mcap", &log);
    let mut rt = vec![200u8];
    let mut buf = [0u8; RECORD_SIZE];
    for r in &records[..2] {
        r.encode(&mut buf);
        rt.extend_from_slice(&buf);
    }
    write("flightlog_roundtrip", "two_ticks", &rt);

    copy_files("servo_config", "targets/processes/servo/config");
    copy_files("sim_scenario", "targets/processes/sim/scenarios");

    let c = fixed_config();
    let f = steps[0].frame.expect("the first tick has a frame");
    let json = DesiredKeypointsJson {
        format: Some(DESIRED_FORMAT.into()),
        image: Some("desired.png".into()),
        model: None,
        confidence_threshold: Some(0.3),
        bbox: None,
        crop_box: None,
        image_width_px: c.servo.intrinsics.width_px,
        image_height_px: c.servo.intrinsics.height_px,
        keypoints: f
            .keypoints()
            .iter()
            .map(|k| DesiredKeypointJson {
                index: None,
                name: None,
                u_px: k.u_px,
                v_px: k.v_px,
                confidence: k.confidence,
                detected: k.flags & keypoint_flags::DETECTED != 0,
                flags: Some(k.flags),
            })
            .collect(),
    };
    write(
        "desired_keypoints_json",
        "desired.json",
        serde_json::to_string_pretty(&json)
            .expect("serialises")
            .as_bytes(),
    );
    let names = firmware_core::category::CAR_KEYPOINT_NAMES;
    let quoted: Vec<String> = names.iter().map(|n| format!("{n:?}")).collect();
    write(
        "perception_description",
        "sidecar",
        format!(
            "{{\"keypoint_names\": [{}], \"input_mean\": [0.485, 0.456, 0.406], \
             \"input_std\": [0.229, 0.224, 0.225], \"crop_margin\": 1.25}}\n%%\n\
             heatmap_output=heatmaps\n%%\n\
             in input f32 1,3,256,256\nout stack0 f32 1,14,64,64\nout heatmaps f32 1,14,64,64\n",
            quoted.join(", ")
        )
        .as_bytes(),
    );
    write(
        "perception_description",
        "metadata_dynamic",
        format!(
            "\n%%\nkeypoint_names={}\ninput_width=256\ninput_height=192\n\
             heatmap_width=64\nheatmap_height=48\ninput_mean=0,0,0\ninput_std=1,1,1\n\
             crop_margin=1.5\nnames={{0: 'person', 1: 'bicycle', 2: 'car'}}\n%%\n\
             in input f32 -1,3,-1,-1\nout heatmaps f32 -1,14,-1,-1\n",
            names.join(",")
        )
        .as_bytes(),
    );
    mavlink_seeds();
    println!("seeds written to {}", root().join("fuzz/seeds").display());
}

/// One `mavlink_link` chunk: `op`, the length, the bytes.
fn mavlink_chunk(seed: &mut Vec<u8>, op: u8, bytes: &[u8]) {
    seed.push(op);
    seed.extend_from_slice(&(bytes.len() as u16).to_le_bytes());
    seed.extend_from_slice(bytes);
}

/// What the emulated autopilot (`crossvs_mavlink::emu`, sans-IO) sends a companion for 0.6 s
/// after being armed, as PX4 (ODOMETRY and LOCAL_POSITION_NED + ATTITUDE) and as ArduPilot
/// (LOCAL_POSITION_NED + ATTITUDE): 20 ms datagrams with servo set-points between them; the
/// same bytes as a serial stream in 61-byte chunks; and signed, with fixed signature
/// timestamps and zero signatures (a real signature's timestamp would make the seed differ
/// per run and be refused as a replay a minute later anyway; the fuzzer cannot forge one).
fn mavlink_seeds() {
    use crossvs_mavlink::autopilot::Autopilot;
    use crossvs_mavlink::codec::dialect::{MavCmd, COMMAND_LONG_DATA};
    use crossvs_mavlink::codec::{Encoder, MavMessage, SigningKey};
    use crossvs_mavlink::emu::{EmuConfig, OdometryStreams, Source, Streams, Vehicle};
    let key = SigningKey {
        key: [0x42; 32],
        link_id: 0,
        allow_unsigned: false,
    };
    let cases = [
        ("px4", Autopilot::Px4, OdometryStreams::Both),
        ("ardupilot", Autopilot::ArduPilot, OdometryStreams::LocalPosition),
    ];
    for (name, autopilot, odometry) in cases {
        let config = EmuConfig {
            autopilot,
            ..EmuConfig::default()
        };
        let mut v = Vehicle::new(config, ModelParams::default(), [0.0; 3], 0.3, 100.0);
        v.set_streams(Streams::new(odometry, 50.0));
        let mut plain = Encoder::new(1, 1, None);
        let mut signing = Encoder::new(1, 1, Some(key));
        let (mut udp, mut signed, mut stream) = (Vec::new(), Vec::new(), Vec::new());
        let mut timestamp: u64 = 1 << 47;
        for step in 0..30 {
            let mut out = Vec::new();
            if step == 5 {
                let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: 1.0,
                    command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                });
                let companion = Source {
                    system_id: 1,
                    component_id: 191,
                };
                v.handle(companion, &arm, &mut out);
            }
            v.step(0.02);
            v.telemetry(&mut out);
            out.extend(v.take_texts());
            let (mut dg, mut sdg) = (Vec::new(), Vec::new());
            for m in &out {
                plain.encode(m, &mut dg);
                let at = sdg.len();
                let n = signing.encode(m, &mut sdg);
                let frame = &mut sdg[at..at + n];
                frame[n - 12..n - 6].copy_from_slice(&timestamp.to_le_bytes()[..6]);
                frame[n - 6..].fill(0);
                timestamp += 1;
            }
            mavlink_chunk(&mut udp, 4 << 2, &dg);
            mavlink_chunk(&mut signed, (4 << 2) | 2, &sdg);
            stream.extend_from_slice(&dg);
            if step % 10 == 0 {
                let sp: Vec<u8> = [0.5f32, 0.1, -0.2, 0.3]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect();
                mavlink_chunk(&mut udp, 3, &sp);
            }
        }
        write("mavlink_link", &format!("{name}_udp"), &udp);
        write("mavlink_link", &format!("{name}_signed"), &signed);
        let mut serial = Vec::new();
        for chunk in stream.chunks(61) {
            mavlink_chunk(&mut serial, (1 << 2) | 1, chunk);
        }
        write("mavlink_link", &format!("{name}_serial"), &serial);
    }
}
