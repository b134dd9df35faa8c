//! The link's two threads and what they share with [`super::BebopLink`]'s methods: the
//! TCP handshake, the receive loop (events, acknowledgements, pings) with the PCMD tick,
//! and the reconnect loop.

// The threads work on the link's shared state (`Shared`, `Inner`, `Tracked`) with the
// parent's imports.
use super::*;

/// The TCP handshake: returns the drone's c2d port.
pub(super) fn handshake(
    addr: SocketAddr,
    d2c_port: u16,
    name: &str,
    timeout: Duration,
) -> Result<u16, BebopError> {
    let t0 = Instant::now();
    let timeout_ms = timeout.as_millis() as u64;
    let timed_out = || BebopError::HandshakeTimeout { addr, timeout_ms };
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(|e| {
        if e.kind() == std::io::ErrorKind::TimedOut {
            timed_out()
        } else {
            BebopError::Io {
                what: "handshake connect",
                source: e,
            }
        }
    })?;
    let io = |what| move |source| BebopError::Io { what, source };
    s.set_nodelay(true).map_err(io("handshake socket"))?;
    s.write_all(&ConnectRequest::new(d2c_port, name).to_bytes())
        .map_err(io("handshake write"))?;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let left = timeout.saturating_sub(t0.elapsed());
        if left.is_zero() {
            return Err(timed_out());
        }
        s.set_read_timeout(Some(left))
            .map_err(io("handshake socket"))?;
        match s.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                if buf.contains(&0) || buf.len() > crate::handshake::MAX_HANDSHAKE_LEN {
                    break;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Err(timed_out())
            }
            Err(e) => return Err(io("handshake read")(e)),
        }
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let accepted =
        parse_response(&buf[..end]).map_err(|source| BebopError::Handshake { addr, source })?;
    Ok(accepted.c2d_port)
}

pub(super) fn handle_event(shared: &Shared, g: &mut Inner, now: u64, ev: SessionEvent) {
    let SessionEvent::Message { message, .. } = ev else {
        if let SessionEvent::Dropped { buffer_id, seq } = ev {
            warn!(buffer_id, seq, "command not acknowledged after its retries");
        }
        return;
    };
    let t = &mut g.tracked;
    let set = |t: &mut Tracked, s: Setting, r: SettingRange| {
        t.settings[s as usize] = Some(r);
        t.setting_counts[s as usize] += 1;
    };
    match message {
        Message::FlyingStateChanged(Ok(s)) => {
            if s == FlyingState::TakingOff || t.odom.is_none() {
                // The odometry frame is FLU at take-off.
                t.odom = Some(OdomFrame::at_heading(f64::from(t.attitude[2])));
                t.position_odom = [0.0, 0.0, t.altitude_m];
            }
            if t.flying_state != Some(s) {
                info!(state = ?s, "flying state");
            }
            t.flying_state = Some(s);
            if !s.is_airborne() {
                g.tracker.reset();
            }
        }
        Message::FlyingStateChanged(Err(raw)) => warn!(raw, "unknown flying state"),
        Message::SpeedChanged {
            speed_x,
            speed_y,
            speed_z,
        } if speed_x.is_finite() && speed_y.is_finite() && speed_z.is_finite() => {
            t.speed_ned = [speed_x, speed_y, speed_z];
            if let (Some(odom), Some(last)) = (t.odom, t.last_speed_ns) {
                let dt = (now.saturating_sub(last) as f64 * 1e-9).min(0.5);
                let v = odom.velocity(t.speed_ned.map(f64::from));
                if v.iter().all(|x| x.is_finite()) {
                    t.position_odom[0] += v[0] * dt;
                    t.position_odom[1] += v[1] * dt;
                }
            }
            t.last_speed_ns = Some(now);
            t.last_navdata_ns = shared.clock.now_ns();
        }
        Message::AttitudeChanged { roll, pitch, yaw }
            if roll.is_finite() && pitch.is_finite() && yaw.is_finite() =>
        {
            t.attitude = [roll, pitch, yaw];
            if !t.have_attitude && t.flying_state.is_some() {
                t.odom = Some(OdomFrame::at_heading(f64::from(yaw)));
            }
            t.have_attitude = true;
        }
        Message::AltitudeChanged(a) if a.is_finite() => {
            t.altitude_m = a;
            t.position_odom[2] = a;
        }
        Message::BatteryStateChanged(b) => t.battery_pct = Some(b),
        Message::MaxTiltChanged(r) => set(t, Setting::MaxTilt, r),
        Message::MaxVerticalSpeedChanged(r) => set(t, Setting::MaxVerticalSpeed, r),
        Message::MaxRotationSpeedChanged(r) => set(t, Setting::MaxRotationSpeed, r),
        Message::MaxAltitudeChanged(r) => set(t, Setting::MaxAltitude, r),
        Message::AllStatesChanged => t.all_states += 1,
        Message::AllSettingsChanged => t.all_settings += 1,
        _ => {}
    }
}

pub(super) fn tick(shared: &Shared, g: &mut Inner, now: u64) {
    let cfg = &shared.config;
    let silent = g.session.is_silent(
        now,
        g.connected_at_ns,
        cfg.link_timeout_ms.saturating_mul(1_000_000),
    );
    if silent && g.link_up {
        g.link_up = false;
        g.link_losses += 1;
        g.tracker.reset();
        warn!("link lost: nothing received for {} ms", cfg.link_timeout_ms);
        shared.changed.notify_all();
    } else if !silent && !g.link_up {
        g.link_up = true;
        info!("link up again");
        shared.changed.notify_all();
    }
    let dt = g
        .last_tick_ns
        .map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
    g.last_tick_ns = Some(now);
    g.setpoint_pending = false;
    let t = &g.tracked;
    let airborne = t.flying_state.is_some_and(FlyingState::is_airborne);
    // Battery floor: land once.
    if airborne
        && !g.battery_landing
        && t.battery_pct
            .is_some_and(|b| f64::from(b) <= cfg.safety.battery_floor_pct)
    {
        warn!(battery = ?t.battery_pct, "battery at the floor: landing");
        g.battery_landing = true;
        g.setpoint = None;
        let _ = g.session.send_message(now, &Message::Landing, &mut g.out);
    }
    let timeout_ns = cfg.tracking.command_timeout_ms.saturating_mul(1_000_000);
    let fresh = g
        .setpoint
        .filter(|(_, at)| now.saturating_sub(*at) <= timeout_ns)
        .map(|(sp, _)| sp);
    let t = &g.tracked;
    let flies = g.link_up && airborne && !g.battery_landing;
    // A set-point this PCMD is the first to carry (reported after the datagram left).
    let new_setpoint = (flies
        && fresh.is_some()
        && g.last_delivery.map(|d| d.command_time_ns) != Some(g.setpoint_command_ns))
    .then_some(g.setpoint_command_ns);
    let pcmd = if flies {
        let yaw_odom = t
            .odom
            .map(|o| {
                o.attitude(
                    f64::from(t.attitude[0]),
                    f64::from(t.attitude[1]),
                    f64::from(t.attitude[2]),
                )[2]
            })
            .unwrap_or(0.0);
        let limited = fresh.map(|sp| limit_command(sp, &cfg.safety, t.position_odom, yaw_odom));
        g.limits = limited.map(|l| l.1).unwrap_or_default();
        let setting = |s: Setting, default: f32| {
            f64::from(t.settings[s as usize].map_or(default, |r| r.current))
        };
        let input = TrackerInput {
            setpoint: limited.map(|l| l.0),
            speed_ned: t.speed_ned.map(f64::from),
            yaw_ned: f64::from(t.attitude[2]),
            max_tilt_deg: setting(Setting::MaxTilt, cfg.settings.max_tilt_deg),
            max_vertical_speed_m_s: setting(
                Setting::MaxVerticalSpeed,
                cfg.settings.max_vertical_speed_m_s,
            ),
            max_rotation_speed_deg_s: setting(
                Setting::MaxRotationSpeed,
                cfg.settings.max_rotation_speed_deg_s,
            ),
        };
        g.tracker.update(&input, dt)
    } else {
        g.tracker.reset();
        Pcmd::HOVER
    };
    if !g.link_up && !pcmd.is_hover() {
        g.pcmd_active_while_down += 1;
    }
    g.last_pcmd = pcmd;
    g.pcmd_sent += 1;
    let _ = g
        .session
        .send_message(now, &Message::Pcmd(pcmd), &mut g.out);
    let mut events = Vec::new();
    g.session.poll(now, &mut g.out, &mut events);
    for ev in events {
        handle_event(shared, g, now, ev);
    }
    shared.flush(g);
    if let Some(command_time_ns) = new_setpoint {
        g.last_delivery = Some(PcmdDelivery {
            command_time_ns,
            sent_ns: shared.clock.now_ns(),
        });
    }
}

pub(super) fn link_thread(shared: &Shared) {
    let period = Duration::from_millis(shared.config.pcmd_period_ms);
    let mut next_tick = Instant::now();
    let mut buf = vec![0u8; 65_536];
    let mut events = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        let mut wait = next_tick.saturating_duration_since(Instant::now());
        if shared.config.pcmd_on_new_setpoint {
            // A set-point that arrived within the minimum interval goes when it ends.
            let g = shared.lock();
            if let (true, Some(t)) = (g.setpoint_pending, g.last_tick_ns) {
                let due = t.saturating_add(EARLY_PCMD_MIN_INTERVAL_MS * 1_000_000);
                let left = due.saturating_sub(shared.clock.now_ns());
                wait = wait.min(Duration::from_nanos(left));
            }
        }
        let wait = wait.max(Duration::from_micros(500));
        let _ = shared.socket.set_read_timeout(Some(wait));
        let received = shared.socket.recv_from(&mut buf);
        let now = shared.clock.now_ns();
        // An empty datagram from the socket itself is `send`'s wake-up, not the drone.
        let woken = received.as_ref().is_ok_and(|(n, from)| {
            *n == 0 && from.port() == shared.wake_addr.port() && from.ip().is_loopback()
        });
        if let Some((n, from)) = received.as_ref().ok().filter(|_| !woken).copied() {
            let mut g = shared.lock();
            let g = &mut *g;
            if from.ip() == g.drone_c2d.ip() {
                events.clear();
                g.session.receive(now, &buf[..n], &mut g.out, &mut events);
                for ev in events.drain(..) {
                    handle_event(shared, g, now, ev);
                }
                shared.flush(g);
                shared.changed.notify_all();
            }
        }
        let early = shared.config.pcmd_on_new_setpoint && {
            let g = shared.lock();
            g.setpoint_pending
                && g.last_tick_ns.is_none_or(|t| {
                    shared.clock.now_ns().saturating_sub(t)
                        >= EARLY_PCMD_MIN_INTERVAL_MS * 1_000_000
                })
        };
        if early || Instant::now() >= next_tick {
            next_tick += period;
            if early || next_tick < Instant::now() {
                next_tick = Instant::now() + period;
            }
            let now = shared.clock.now_ns();
            let mut g = shared.lock();
            tick(shared, &mut g, now);
        }
    }
}

pub(super) fn reconnect_thread(shared: &Shared, d2c_port: u16) {
    let cfg = &shared.config;
    let interval = Duration::from_millis(cfg.reconnect_interval_ms);
    let attempt_timeout = Duration::from_millis(cfg.connect_timeout_ms.min(500));
    while !shared.stop.load(Ordering::Relaxed) {
        {
            let g = shared.lock();
            if g.link_up && !g.pending_push {
                drop(
                    shared
                        .changed
                        .wait_timeout(g, Duration::from_millis(100))
                        .unwrap_or_else(|p| p.into_inner()),
                );
                continue;
            }
        }
        let pending_push = shared.lock().pending_push;
        if !pending_push {
            match handshake(cfg.drone, d2c_port, &cfg.controller_name, attempt_timeout) {
                Ok(c2d) => {
                    let now = shared.clock.now_ns();
                    let mut g = shared.lock();
                    g.session.reset();
                    g.drone_c2d = SocketAddr::new(cfg.drone.ip(), c2d);
                    g.connected_at_ns = now;
                    g.reconnects += 1;
                    g.pending_push = true;
                    // The handshake is proof of life; data must now follow within
                    // link_timeout_ms or the link is lost again.
                    g.link_up = true;
                    g.tracker.reset();
                    shared.changed.notify_all();
                    info!(c2d, "reconnected");
                    let g = &mut *g;
                    let _ = g
                        .session
                        .send_message(now, &Message::AllSettings, &mut g.out);
                    let _ = g.session.send_message(now, &Message::AllStates, &mut g.out);
                    shared.flush(g);
                }
                Err(e) => {
                    debug!("reconnect: {e}");
                    std::thread::sleep(interval);
                    continue;
                }
            }
        }
        // Push the settings again (the drone may have restarted with its defaults).
        let s = cfg.settings;
        let now = shared.clock.now_ns();
        {
            let mut g = shared.lock();
            let g = &mut *g;
            for m in [
                Setting::MaxTilt.command(s.max_tilt_deg),
                Setting::MaxVerticalSpeed.command(s.max_vertical_speed_m_s),
                Setting::MaxRotationSpeed.command(s.max_rotation_speed_deg_s),
                Setting::MaxAltitude.command(s.max_altitude_m),
            ] {
                let _ = g.session.send_message(now, &m, &mut g.out);
            }
            shared.flush(g);
            g.pending_push = false;
        }
    }
}
