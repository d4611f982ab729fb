//! steadytip-bridge: the instrument is a hardware front end on the wire protocol
//! (docs/wire-protocol.md) over UDP or a serial line. Sensor frames in → `raw` at the
//! device's rate, device time mapped to CLOCK_MONOTONIC; each `command` → a command frame
//! out; safe (zero-drive) frames when the host side stops answering.
//!
//! One thread sleeps in ppoll on the link's fd and on the fd of the `command` listener, so a
//! frame and a command each wake it at once. Nothing from the wire can make it panic: every
//! byte goes through the CRC-checked decoder, and rejects are counted and logged.

use clap::Parser;
use std::time::Duration;
use steadytip_bridge::{
    raw_from_frame, BridgeConfig, BridgeError, BridgeReport, DriveRamp, Transport,
};
use steadytip_contract::{flags, CommandSample, RawSample, Stage, PERIOD_NS};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::hist::Hist;
use steadytip_runtime::stderr_line;
use steadytip_runtime::{
    exit_on_error, signals, Input, InstrumentArgs, Output, Role, ServiceArgs, Shell,
};
use steadytip_sim::{CommandGate, MotionLimit, Verdict, MAX_COMMAND_AGE_NS};
use steadytip_wire::frame::command_status;
use steadytip_wire::{
    poll_readable, receive_datagram, ClockSync, CommandFrame, Frame, FrameError, Link, RxCounters,
    Sent, SeqTracker, SeqVerdict, StreamDecoder,
};

/// While no sensor frame arrives, a keep-alive (safe, zero drive) goes out this often: the
/// device learns the host is there, and holds zero drive.
const KEEPALIVE_NS: u64 = 100_000_000;
/// A partial stream frame followed by this much silence was cut short.
const STREAM_IDLE_NS: u64 = 20_000_000;
/// Rejected frames are logged one by one up to this many, then summed once a second.
const LOG_EACH_FIRST: u64 = 10;
/// A failed tty is reopened this often.
const REOPEN_NS: u64 = 200_000_000;
/// The ramp to the safe drive on the way out takes at most this long (the launcher's stop
/// grace and a dead launcher's 1 s both leave room).
const SHUTDOWN_RAMP_MAX_NS: u64 = 200_000_000;

/// steadytip-bridge: the hardware instrument (config section `[bridge]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
    // `--samples` counts published `raw` samples; the device's clock sets the pace, so
    // `--epoch-ns` and `--spin-us` are accepted for the launcher's sake and ignored.
    #[command(flatten)]
    inst: InstrumentArgs,
}

fn open_link(cfg: &BridgeConfig) -> Result<Link, BridgeError> {
    Ok(match cfg.transport {
        Transport::Udp => Link::udp(&cfg.udp_listen, &cfg.udp_device)?,
        Transport::Serial => Link::serial(&cfg.device, cfg.baud)?,
    })
}

/// Why a safe frame goes out.
#[derive(Clone, Copy)]
enum Safe {
    /// The device is silent: the host announces itself.
    KeepAlive,
    /// A published sample went unanswered past `host_timeout_ms`.
    HostTimeout,
    /// The bridge is on its way out.
    Exit,
}

struct Bridge {
    cfg: BridgeConfig,
    link: Option<Link>,
    decoder: StreamDecoder,
    dgram: RxCounters,
    seq: SeqTracker,
    clock: ClockSync,
    report: BridgeReport,
    latency: Hist,
    /// Recent (seq, mapped time), to judge commands late and measure latency.
    recent: std::collections::VecDeque<(u64, u64)>,
    /// Published samples no command has answered yet: (seq, publish time).
    unanswered: std::collections::VecDeque<(u64, u64)>,
    last_frame_ns: u64,
    last_bytes_ns: u64,
    next_keepalive_ns: u64,
    command_count: u32,
    /// The drive last sent; safe frames ramp it to the safe drive.
    drive: DriveRamp,
    /// Stale tracking commands refused, and every drive through the motion limit.
    gate: CommandGate,
    /// Counts not yet handed to the shell's health (stale refused, motion limited).
    unreported: (u64, u64),
    /// Host drops counted by links that failed and were replaced.
    host_drops_closed: u64,
    /// Rejects already logged; and the totals at the last summary line.
    logged: u64,
    summarised: RxCounters,
    next_summary_ns: u64,
    link_failed_ns: Option<u64>,
    buf: Vec<u8>,
}

impl Bridge {
    fn rx(&self) -> RxCounters {
        self.decoder.counters.plus(&self.dgram)
    }

    fn reject(&mut self, e: &FrameError) {
        if matches!(e, FrameError::Garbage(_)) {
            return;
        }
        self.logged += 1;
        if self.logged <= LOG_EACH_FIRST {
            stderr_line(&format!(
                "steadytip-bridge: dropped a frame: {e}{}",
                if self.logged == LOG_EACH_FIRST {
                    " (further drops are summed once a second)"
                } else {
                    ""
                }
            ));
        }
    }

    fn send_frame(&mut self, f: CommandFrame) -> Result<(), BridgeError> {
        let Some(link) = self.link.as_mut() else {
            return Ok(());
        };
        match link.send(&f.encode()) {
            Ok(Sent::All) => {
                self.report.commands_sent += 1;
                self.command_count = self.command_count.wrapping_add(1);
            }
            // A cut command frame is as lost to the device as one never sent.
            Ok(Sent::Dropped | Sent::Cut) => self.report.commands_dropped += 1,
            Err(e) => self.link_down(&e.to_string()),
        }
        Ok(())
    }

    fn safe_frame(&mut self, sample_seq: u32, why: Safe) -> Result<(), BridgeError> {
        let mut status = command_status::SAFE;
        match why {
            Safe::KeepAlive => {
                status |= command_status::KEEPALIVE;
                self.report.keepalives += 1;
            }
            Safe::HostTimeout => self.report.safe_commands += 1,
            Safe::Exit => self.report.shutdown_frames += 1,
        }
        let target = self.drive.toward(self.cfg.safe_piezo_v);
        let v = self.limited(&target, now_ns());
        let f = CommandFrame {
            sample_seq,
            command_count: self.command_count,
            status,
            piezo_v: v.map(|v| v as f32),
        };
        self.send_frame(f)
    }

    /// The bridge's own drive (its safe output, its shutdown ramp) `target_v` through the
    /// motion limit at `now`: the drive to send, taken as sent. A cut here is not counted:
    /// the count is of commands that asked for too much motion, and this drive is the
    /// bridge's own, paced by the limit itself.
    fn limited(&mut self, target_v: &[f64; 3], now: u64) -> [f64; 3] {
        let v = self.gate.own_drive(target_v, now as f64 * 1e-9);
        self.drive.sent(v);
        v
    }

    fn count_limited(&mut self) {
        self.report.motion_limited += 1;
        self.unreported.1 += 1;
    }

    /// The drive ramps to the safe drive, one SAFE frame per period, each through the motion
    /// limit, so the device is left in its safe state whatever the host does next. Bounded
    /// by `max_ns` (the farthest stack from the safe drive at `safe_slew_v_per_s` sets the
    /// length: 50 ms from neutral by default).
    fn ramp_to_safe(&mut self, max_ns: u64) -> Result<(), BridgeError> {
        let end = now_ns() + max_ns;
        let mut next = now_ns();
        loop {
            let reached = self
                .gate
                .drive_v()
                .iter()
                .zip(self.cfg.safe_piezo_v)
                .all(|(v, s)| (v - s).abs() < 1e-9);
            self.safe_frame(0, Safe::Exit)?;
            if reached || self.link.is_none() || now_ns() > end {
                return Ok(());
            }
            next += PERIOD_NS;
            let now = now_ns();
            if next > now {
                std::thread::sleep(Duration::from_nanos(next - now));
            }
        }
    }

    fn link_down(&mut self, why: &str) {
        if let Some(l) = self.link.take() {
            self.host_drops_closed += l.host_drops();
            self.report.link_down += 1;
            stderr_line(&format!(
                "steadytip-bridge: link failed ({why}); reopening every 200 ms"
            ));
        }
        self.link_failed_ns = Some(now_ns());
    }

    /// One sensor frame received at `rx_ns`: publish it if it is new.
    fn on_sensor(
        &mut self,
        f: steadytip_wire::SensorFrame,
        rx_ns: u64,
        raw_out: &Output<RawSample>,
        budget_left: u64,
    ) -> Result<bool, BridgeError> {
        self.last_frame_ns = rx_ns;
        let seq = match self.seq.observe(f.seq) {
            SeqVerdict::New { seq, gap } => {
                // Logged one by one only at first: a lossy link must not flood the journal.
                if gap > 0 && self.seq.counters.lost <= LOG_EACH_FIRST {
                    stderr_line(&format!(
                        "steadytip-bridge: {gap} sensor frame(s) lost before device seq {}",
                        f.seq
                    ));
                }
                seq
            }
            SeqVerdict::Reset(seq) => {
                stderr_line(&format!(
                    "steadytip-bridge: device seq jumped back to {} (device restart): clock \
                     estimate reset",
                    f.seq
                ));
                self.clock.reset();
                self.unanswered.clear();
                seq
            }
            // Stale or repeated: the pipeline has moved on. Counted by the tracker.
            SeqVerdict::Reordered(_) | SeqVerdict::Duplicate(_) | SeqVerdict::TooOld => {
                return Ok(false)
            }
        };
        self.clock.observe(f.device_time_ns, rx_ns);
        let t_sample = self.clock.to_host_ns(f.device_time_ns).unwrap_or(rx_ns);
        let mut raw = raw_from_frame(&f, seq, t_sample);
        if rx_ns > t_sample + PERIOD_NS {
            raw.header.flags |= flags::LATE;
            self.report.late_samples += 1;
        }
        if budget_left == 1 {
            raw.header.flags |= flags::END_OF_RUN;
        }
        raw.header.stamp(Stage::Instrument, now_ns());
        raw_out
            .send(&raw)
            .map_err(|e| BridgeError::Io(e.to_string()))?;
        self.report.published += 1;
        self.recent.push_back((seq, t_sample));
        while self.recent.len() > 64 {
            self.recent.pop_front();
        }
        let pub_ns = now_ns();
        self.unanswered.push_back((seq, pub_ns));
        while self.unanswered.len() > 4096 {
            self.unanswered.pop_front();
        }
        // The host side has had a sample for longer than its timeout without answering it
        // (timed from our publish, so a stall of the bridge itself is not taken for one of
        // the host): the device gets the safe drive for this sample instead of nothing.
        if let Some(&(_, oldest_ns)) = self.unanswered.front() {
            if pub_ns.saturating_sub(oldest_ns) as f64 > self.cfg.host_timeout_ms * 1e6 {
                self.safe_frame(f.seq, Safe::HostTimeout)?;
            }
        }
        Ok(true)
    }

    /// One `command` from actuation: its frame goes out now, unless it is stale.
    fn on_command(&mut self, c: &CommandSample) -> Result<(), BridgeError> {
        let now = now_ns();
        let t_sample = self
            .recent
            .iter()
            .find(|(s, _)| *s == c.header.seq)
            .map(|(_, t)| *t)
            .unwrap_or(c.header.t_sample_ns);
        let tracking = c.header.flags & flags::STALE_INPUT == 0;
        // Non-finite drive never reaches the device: actuation's safety layer should not
        // emit one, and if it did the safe drive goes out instead.
        let finite = c.piezo_v.iter().all(|v| v.is_finite());
        let v = if finite {
            match self
                .gate
                .admit(c, 0, now.saturating_sub(t_sample), now as f64 * 1e-9)
            {
                // Not an answer either: its sample stays unanswered, so a host side that
                // keeps answering too late meets the host timeout (safe output).
                Verdict::RefusedStale => {
                    self.report.stale_refused += 1;
                    self.unreported.0 += 1;
                    return Ok(());
                }
                Verdict::Apply {
                    piezo_v: drive_v,
                    cut,
                    rejoining,
                } => {
                    if rejoining {
                        self.report.rejoin_cuts += 1;
                    } else if cut {
                        self.count_limited();
                    }
                    self.drive.sent(drive_v);
                    drive_v
                }
            }
        } else {
            let target = self.drive.toward(self.cfg.safe_piezo_v);
            self.limited(&target, now)
        };
        while self
            .unanswered
            .front()
            .is_some_and(|(s, _)| *s <= c.header.seq)
        {
            self.unanswered.pop_front();
        }
        let mut status = 0;
        if !finite {
            status |= command_status::SAFE;
        }
        if c.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL) != 0 {
            status |= command_status::HOST_HOLD;
        }
        if now > t_sample + PERIOD_NS {
            status |= command_status::LATE;
            if tracking {
                self.report.late_commands += 1;
            }
        }
        let f = CommandFrame {
            sample_seq: c.header.seq as u32,
            command_count: self.command_count,
            status,
            piezo_v: v.map(|x| x as f32),
        };
        self.send_frame(f)?;
        self.latency.record(now_ns().saturating_sub(t_sample));
        Ok(())
    }

    /// Read everything the link has; returns how many samples were published.
    fn read_link(
        &mut self,
        raw_out: &Output<RawSample>,
        budget_left: u64,
    ) -> Result<u64, BridgeError> {
        let mut published = 0;
        loop {
            let Some(link) = self.link.as_mut() else {
                return Ok(published);
            };
            let is_stream = link.is_stream();
            let n = match link.recv(&mut self.buf) {
                Ok(Some(n)) => n,
                Ok(None) => return Ok(published),
                Err(e) => {
                    self.link_down(&e.to_string());
                    return Ok(published);
                }
            };
            let rx_ns = now_ns();
            // A raw tty (VMIN = VTIME = 0) reads 0 bytes when it has none; a hang-up is an
            // error (EIO), handled above.
            if n == 0 {
                return Ok(published);
            }
            let mut frames = Vec::new();
            if is_stream {
                self.last_bytes_ns = rx_ns;
                self.decoder.push(&self.buf[..n]);
                while let Some(r) = self.decoder.next_frame() {
                    frames.push(r);
                }
            } else {
                frames.push(receive_datagram(&self.buf[..n], &mut self.dgram));
            }
            for r in frames {
                match r {
                    Ok(Frame::Sensor(f)) => {
                        let left = budget_left.saturating_sub(published);
                        if left > 0 && self.on_sensor(f, rx_ns, raw_out, left)? {
                            published += 1;
                        }
                    }
                    Ok(Frame::Command(_)) => {
                        self.report.unexpected_frames += 1;
                        self.reject(&FrameError::UnknownType(
                            steadytip_wire::frame::TYPE_COMMAND,
                        ));
                    }
                    Err(e) => self.reject(&e),
                }
            }
        }
    }

    /// Once a second: a summary line of new rejects, and the report file.
    fn periodic(&mut self, now: u64) -> Result<(), BridgeError> {
        if now < self.next_summary_ns {
            return Ok(());
        }
        self.next_summary_ns = now + 1_000_000_000;
        let rx = self.rx();
        let new = rx.rejected() - self.summarised.rejected();
        if new > 0 && self.logged > LOG_EACH_FIRST {
            stderr_line(&format!(
                "steadytip-bridge: last second: {new} frames dropped (totals: {} CRC, {} \
                 truncated, {} wrong version, {} unknown type, {} bad header, {} bad \
                 datagrams; {} garbage bytes; seq: {} lost, {} reordered, {} duplicate)",
                rx.crc_errors,
                rx.truncated,
                rx.wrong_version,
                rx.unknown_type,
                rx.bad_header,
                rx.bad_datagrams,
                rx.garbage_bytes,
                self.seq.counters.lost,
                self.seq.counters.reordered,
                self.seq.counters.duplicates
            ));
        }
        self.summarised = rx;
        self.write_report()
    }

    fn snapshot(&mut self) -> BridgeReport {
        let mut r = self.report.clone();
        r.rx = self.rx();
        r.seq = self.seq.counters;
        (r.first_seq, r.last_seq) = match self.seq.range() {
            Some((a, b)) => (Some(a), Some(b)),
            None => (None, None),
        };
        r.clock = self.clock.estimate();
        r.latency_us = self.latency.percentiles_us();
        r.host_drops = self.host_drops_closed + self.link.as_ref().map_or(0, Link::host_drops);
        r.foreign_rejected = steadytip_runtime::owners::foreign_rejected();
        r
    }

    /// Hand the stale-refused and motion-limited counts to the shell's health.
    fn report_counts(&mut self, shell: &mut Shell) {
        let (stale, limited) = std::mem::take(&mut self.unreported);
        if stale > 0 {
            shell.stale_refused(stale);
        }
        if limited > 0 {
            shell.motion_limited(limited);
        }
    }

    fn write_report(&mut self) -> Result<(), BridgeError> {
        if self.cfg.report_file.is_empty() {
            return Ok(());
        }
        let r = self.snapshot();
        let text = serde_json::to_string_pretty(&r).map_err(|e| BridgeError::Io(e.to_string()))?;
        // Written aside and renamed: a reader never sees half a file.
        let tmp = format!("{}.tmp", self.cfg.report_file);
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &self.cfg.report_file))
            .map_err(|e| {
                BridgeError::Io(format!("bridge.report_file {}: {e}", self.cfg.report_file))
            })
    }
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: BridgeConfig = cli.svc.section("bridge")?;
    cfg.validate()?;
    let mut shell = Shell::start("instrument", &cli.svc)?;
    let raw_out = shell.bus.output::<RawSample>("raw")?;
    let commands: Input<CommandSample> = shell.bus.input("command", Role::Stage)?;
    let listener_fd = {
        use iceoryx2::prelude::FileDescriptorBased;
        let l = commands.listener().ok_or("command input has no listener")?;
        // SAFETY: the fd stays owned by the listener, which outlives every poll below.
        unsafe { l.file_descriptor().native_handle() }
    };
    let link = open_link(&cfg)?;
    let transport = match cfg.transport {
        Transport::Udp => format!("udp {} ⇄ {}", cfg.udp_listen, cfg.udp_device),
        Transport::Serial => format!("serial {} at {} baud", cfg.device, cfg.baud),
    };
    stderr_line(&format!("steadytip-bridge: {transport}"));
    let drive = DriveRamp::new(
        cfg.safe_piezo_v,
        cfg.safe_slew_v_per_s * PERIOD_NS as f64 * 1e-9,
    );
    let sim: steadytip_sim::SimConfig = cli.svc.section("sim")?;
    // The device starts at the safe drive: the instrument's own, until a command passes.
    let amp = &sim.manipulator.amplifier;
    let limit = MotionLimit::new(
        &cfg.motion_limit,
        &sim.manipulator.kinematics_config(),
        [amp.min_v, amp.max_v],
        cfg.safe_piezo_v,
    )
    .map_err(|e| BridgeError::Config(format!("bridge.motion_limit: {e}")))?;
    let gate = CommandGate::new(Some(limit), Some(MAX_COMMAND_AGE_NS));
    let mut b = Bridge {
        drive,
        gate,
        unreported: (0, 0),
        host_drops_closed: 0,
        clock: ClockSync::new(cfg.clock()),
        cfg,
        link: Some(link),
        decoder: StreamDecoder::new(),
        dgram: RxCounters::default(),
        seq: SeqTracker::new(),
        report: BridgeReport {
            transport,
            ..Default::default()
        },
        latency: Hist::default(),
        recent: Default::default(),
        unanswered: Default::default(),
        last_frame_ns: 0,
        last_bytes_ns: 0,
        next_keepalive_ns: 0,
        command_count: 0,
        logged: 0,
        summarised: RxCounters::default(),
        next_summary_ns: 0,
        link_failed_ns: None,
        buf: vec![0u8; 65536],
    };
    shell.ready();
    let budget = cli.inst.budget();
    let mut published = 0u64;
    while published < budget && !signals::requested() {
        let now = now_ns();
        // Keep-alives while the device is silent (at start: the device waits for one).
        if now.saturating_sub(b.last_frame_ns) > KEEPALIVE_NS && now >= b.next_keepalive_ns {
            b.next_keepalive_ns = now + KEEPALIVE_NS;
            b.safe_frame(0, Safe::KeepAlive)?;
        }
        if b.link.is_none() && b.link_failed_ns.is_some_and(|t| now > t + REOPEN_NS) {
            match open_link(&b.cfg) {
                Ok(l) => {
                    stderr_line("steadytip-bridge: link reopened");
                    b.link = Some(l);
                    b.link_failed_ns = None;
                    b.decoder.discard_pending();
                }
                Err(_) => b.link_failed_ns = Some(now),
            }
        }
        b.periodic(now)?;
        b.report_counts(&mut shell);
        shell.health_tick();
        let link_fd = b.link.as_ref().map_or(-1, Link::fd);
        // A negative fd is ignored by poll: with the link down only commands wake us.
        let ready = poll_readable([link_fd, listener_fd], Duration::from_millis(10))?;
        // Only a link polled and found empty is quiet. Judged by the time since the last read
        // alone, a stall of this process on a loaded host took the rest of a frame still
        // waiting in the kernel's buffer for a cut, and its bytes then for garbage.
        if !ready[0]
            && b.decoder.pending() > 0
            && now_ns().saturating_sub(b.last_bytes_ns) > STREAM_IDLE_NS
        {
            if let Some(e) = b.decoder.flush_idle() {
                b.reject(&e);
            }
        }
        if ready[0] {
            published += b.read_link(&raw_out, budget - published)?;
            if published > 0 {
                shell.handled(&Default::default());
            }
        }
        if ready[1] || ready[0] {
            commands.clear_events();
            while let Some(c) = commands.recv()? {
                b.on_command(&c)?;
            }
        }
        if b.link.is_none() && b.link_failed_ns.is_none() {
            b.link_failed_ns = Some(now_ns());
        }
        if ready[0] && b.link.is_none() {
            // A hung-up tty polls readable forever: do not spin on it.
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    // The answers to the last samples (and the END_OF_RUN one) are on their way; not after a
    // stop request (the launcher stopping the run, or dead): then the safe state comes first.
    let end = now_ns() + 20_000_000;
    while now_ns() < end && !signals::requested() {
        poll_readable([listener_fd], Duration::from_millis(2))?;
        commands.clear_events();
        while let Some(c) = commands.recv()? {
            b.on_command(&c)?;
        }
    }
    // Whatever ended the run, the device is left at the safe drive, ramped there.
    b.ramp_to_safe(SHUTDOWN_RAMP_MAX_NS)?;
    b.report_counts(&mut shell);
    shell.health_now();
    b.write_report()?;
    let r = b.snapshot();
    stderr_line(&format!(
        "steadytip-bridge: published {} samples; frames {} good, {} CRC errors, {} truncated, \
         {} wrong version, {} bad header/datagram; seq {} lost ({} dropped by this host), {} reordered, {} duplicate; \
         commands {} sent ({} safe, {} keep-alive, {} late, {} ramping to safe at the end), \
         {} refused as stale, {} cut by the motion limit (+{} rejoining the commands), {} foreign dropped; clock offset {} ns, drift {:.3} \
         ppm (fit rms {:.0} ns); sample → command out p50 {:.1} µs, p99 {:.1} µs",
        r.published,
        r.rx.frames,
        r.rx.crc_errors,
        r.rx.truncated,
        r.rx.wrong_version,
        r.rx.bad_header + r.rx.bad_datagrams + r.rx.unknown_type,
        r.seq.lost,
        r.host_drops,
        r.seq.reordered,
        r.seq.duplicates,
        r.commands_sent,
        r.safe_commands,
        r.keepalives,
        r.late_commands,
        r.shutdown_frames,
        r.stale_refused,
        r.motion_limited,
        r.rejoin_cuts,
        r.foreign_rejected,
        r.clock.offset_ns,
        r.clock.device_drift_ppm,
        r.clock.fit_rms_ns,
        r.latency_us.p50,
        r.latency_us.p99
    ));
    Ok(())
}

fn main() {
    exit_on_error("bridge", run(Cli::parse()));
}
