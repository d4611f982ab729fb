//! A device that speaks the wire protocol from the simulator's physics: the sim's
//! [`Instrument`] sampled on a clock of its own (offset, drift, transmit jitter), its frames
//! damaged on purpose (loss, bit flips, truncation, wrong version, reordering, a flood of
//! duplicates), each received command frame applied to the simulated piezo stacks when it
//! arrives. Every fault is drawn from one seed and listed in the report by sample.

use crate::{frame_from_raw, BridgeError, DeviceClock, EmulatorReport};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;
use steadytip_contract::{CommandSample, PERIOD_NS};
use steadytip_evaluate::tip::{TipError, WARMUP_SAMPLES};
use steadytip_runtime::clock::{now_ns, spin_until};
use steadytip_runtime::hist::Hist;
use steadytip_runtime::stderr_line;
use steadytip_sim::{Instrument, SimConfig};
use steadytip_wire::frame::{command_status, HEADER_LEN};
use steadytip_wire::{
    poll_readable, receive_datagram, Frame, Link, Pty, RxCounters, Sent, StreamDecoder,
};

#[derive(Debug, Clone, clap::Args)]
pub struct EmulatorArgs {
    /// Send sensor frames to this host address (the bridge's `udp_listen`).
    #[arg(long, conflicts_with = "pty", required_unless_present = "pty")]
    pub udp: Option<String>,
    /// UDP: the device's own address (the bridge's `udp_device`).
    #[arg(long, default_value = "127.0.0.1:47101")]
    pub bind: String,
    /// Open a pseudo-terminal and speak the byte stream on it; its slave path is printed on
    /// stdout as `pty PATH` (the bridge's `device`).
    #[arg(long)]
    pub pty: bool,
    /// Run config whose `[sim]` section is the physics (default: the simulator's defaults).
    #[arg(long)]
    pub config: Option<String>,
    /// Samples to send, then stop (0 = until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    pub duration_s: f64,
    /// Device clock − host clock at start, s (the host cannot know it).
    #[arg(long, default_value_t = 1000.0, allow_hyphen_values = true)]
    pub clock_offset_s: f64,
    /// Device clock rate error, ppm (positive: the device clock runs fast).
    #[arg(long, default_value_t = 50.0, allow_hyphen_values = true)]
    pub drift_ppm: f64,
    /// Extra transmit delay of each frame after its sampling instant, uniform in 0..J µs.
    #[arg(long, default_value_t = 30.0)]
    pub jitter_us: f64,
    /// Fraction of samples not sent (lost in transit).
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Fraction sent with one payload or CRC bit flipped.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Fraction sent cut short after the header.
    #[arg(long, default_value_t = 0.0)]
    pub truncate: f64,
    /// Fraction sent labelled protocol version 2 (valid CRC).
    #[arg(long, default_value_t = 0.0)]
    pub wrong_version: f64,
    /// Fraction sent after the following sample.
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    /// At this time, send `--flood-frames` duplicates of the current frame back to back.
    #[arg(long, default_value_t = 0.0)]
    pub flood_at_s: f64,
    #[arg(long, default_value_t = 0)]
    pub flood_frames: u64,
    /// Seed of every fault draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Device seq of the first sample (near 4294967295 to exercise the wrap).
    #[arg(long, default_value_t = 0)]
    pub first_seq: u32,
    /// Start streaming only after the host's first frame (as the protocol asks of a device);
    /// give up after this long, s.
    #[arg(long, default_value_t = 30.0)]
    pub wait_host_s: f64,
    /// Spin this long before each sampling instant instead of sleeping, µs.
    #[arg(long, default_value_t = 100)]
    pub spin_us: u64,
    /// Pin to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Run SCHED_FIFO at this priority (0: the normal scheduler). Hardware keeps its sample
    /// clock whatever the host does; an emulator on a busy host only does so above the load.
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
    /// Write the report (faults by sample, clock, commands, round trip) as JSON here.
    #[arg(long)]
    pub report: Option<String>,
}

fn check_fraction(name: &str, v: f64) -> Result<(), BridgeError> {
    if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
        return Err(BridgeError::Config(format!(
            "--{name}: a fraction 0 … 1; got {v}"
        )));
    }
    Ok(())
}

impl EmulatorArgs {
    pub fn validate(&self) -> Result<(), BridgeError> {
        for (n, v) in [
            ("loss", self.loss),
            ("corrupt", self.corrupt),
            ("truncate", self.truncate),
            ("wrong-version", self.wrong_version),
            ("reorder", self.reorder),
        ] {
            check_fraction(n, v)?;
        }
        let sum = self.loss + self.corrupt + self.truncate + self.wrong_version + self.reorder;
        if sum > 1.0 {
            return Err(BridgeError::Config(format!(
                "--loss + --corrupt + --truncate + --wrong-version + --reorder must be ≤ 1; got {sum}"
            )));
        }
        for (n, v, max) in [
            ("duration-s", self.duration_s, 1e7),
            ("jitter-us", self.jitter_us, 400.0),
            ("flood-at-s", self.flood_at_s, 1e7),
            ("wait-host-s", self.wait_host_s, 1e6),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(BridgeError::Config(format!("--{n}: 0 … {max}; got {v}")));
            }
        }
        if !(self.drift_ppm.is_finite() && self.drift_ppm.abs() <= 1000.0) {
            return Err(BridgeError::Config(format!(
                "--drift-ppm: −1000 … 1000; got {}",
                self.drift_ppm
            )));
        }
        if !(self.clock_offset_s.is_finite() && self.clock_offset_s.abs() <= 1e9) {
            return Err(BridgeError::Config(format!(
                "--clock-offset-s: |offset| ≤ 1e9 s; got {}",
                self.clock_offset_s
            )));
        }
        if self.spin_us * 1000 >= PERIOD_NS {
            return Err(BridgeError::Config(format!(
                "--spin-us: below the 500 µs period; got {}",
                self.spin_us
            )));
        }
        Ok(())
    }
}

/// The emulated device's receive side: command frames from the host.
struct HostRx {
    decoder: StreamDecoder,
    counters: RxCounters,
    buf: Vec<u8>,
}

impl HostRx {
    /// Every frame now readable.
    fn drain(&mut self, link: &mut Link) -> Result<Vec<Frame>, BridgeError> {
        let mut out = Vec::new();
        while let Some(n) = link.recv(&mut self.buf)? {
            if n == 0 {
                break;
            }
            if link.is_stream() {
                self.decoder.push(&self.buf[..n]);
                while let Some(r) = self.decoder.next_frame() {
                    if let Ok(f) = r {
                        out.push(f);
                    }
                }
            } else if let Ok(f) = receive_datagram(&self.buf[..n], &mut self.counters) {
                out.push(f);
            }
        }
        Ok(out)
    }

    fn counters(&self) -> RxCounters {
        self.decoder.counters.plus(&self.counters)
    }
}

/// What a fault draw decided for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    None,
    Drop,
    Corrupt,
    Truncate,
    WrongVersion,
    Reorder,
}

/// Run the device until `--duration-s` or a signal; returns its report. `on_ready` gets the
/// pty slave path (or the UDP address) once the link is open.
pub fn run(
    args: &EmulatorArgs,
    mut on_ready: impl FnMut(&str),
) -> Result<EmulatorReport, BridgeError> {
    args.validate()?;
    let sim: SimConfig = match &args.config {
        None => SimConfig::default(),
        Some(p) => steadytip_runtime::config::load_section(p, "sim")
            .map_err(|e| BridgeError::Config(e.to_string()))?,
    };
    let mut inst = Instrument::new(&sim).map_err(|e| BridgeError::Config(e.to_string()))?;
    steadytip_runtime::signals::install();
    for w in steadytip_runtime::rt::setup(args.cpu, false)
        .into_iter()
        .chain(steadytip_runtime::rt::set_fifo(args.rt_priority))
    {
        stderr_line(&format!("steadytip device-emulator: warning: {w}"));
    }
    // The pty must stay open for the whole run: the slave end is held here too.
    let (mut link, _slave, transport) = match &args.udp {
        Some(target) => {
            let l = Link::udp(&args.bind, target)?;
            on_ready(&args.bind);
            (l, None, "udp".to_string())
        }
        None => {
            let (l, slave, path) = Pty::open()?.into_link();
            on_ready(&path);
            (l, Some(slave), "pty".to_string())
        }
    };
    let mut rx = HostRx {
        decoder: StreamDecoder::new(),
        counters: RxCounters::default(),
        buf: vec![0u8; 65536],
    };
    let mut report = EmulatorReport {
        transport,
        first_seq: args.first_seq,
        ..Default::default()
    };
    // The device holds zero drive until the first command.
    let mut last_drive_v = [0.0f32; 3];

    // A device streams once the host is there (the host's keep-alive).
    let give_up = now_ns() + (args.wait_host_s * 1e9) as u64;
    let mut early = Vec::new();
    while early.is_empty() {
        if steadytip_runtime::signals::requested() {
            return Ok(report);
        }
        if now_ns() > give_up {
            return Err(BridgeError::Io(format!(
                "no frame from the host within {} s (--wait-host-s)",
                args.wait_host_s
            )));
        }
        poll_readable([link.fd()], Duration::from_millis(20))?;
        early = rx.drain(&mut link)?;
    }
    count_commands(&mut report, &mut last_drive_v, &early);

    let mono0 = now_ns() + 2_000_000;
    let clock = DeviceClock {
        mono0_ns: mono0,
        device_start_ns: (mono0 as f64 + args.clock_offset_s * 1e9).max(0.0) as u64,
        drift_ppm: args.drift_ppm,
    };
    report.clock = clock;
    let budget = if args.duration_s > 0.0 {
        (args.duration_s * 1e9 / PERIOD_NS as f64).round() as u64
    } else {
        u64::MAX
    };
    let flood_k = (args.flood_at_s * 1e9 / PERIOD_NS as f64).round() as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut rtt = Hist::default();
    let mut held: Option<(u64, Vec<u8>)> = None;
    let mut flooded = false;
    let mut span = CommandedSpan::default();
    let spin_ns = args.spin_us * 1000;
    let mut k = 0u64;
    while k < budget && !steadytip_runtime::signals::requested() {
        let due = clock.mono_of_sample_ns(k);
        // Wait on the link until the spin before the sampling instant: each command acts
        // from its arrival on the device clock, as on hardware.
        loop {
            let now = now_ns();
            for f in rx.drain(&mut link)? {
                if let Frame::Command(c) = f {
                    apply_command(&mut inst, &clock, &c, now);
                    record_rtt(&mut rtt, &clock, args.first_seq, &c, k, now);
                    span.command(&c, args.first_seq);
                    count_commands(&mut report, &mut last_drive_v, &[f]);
                }
            }
            let wake = due.saturating_sub(spin_ns);
            if now >= wake || steadytip_runtime::signals::requested() {
                break;
            }
            poll_readable([link.fd()], Duration::from_nanos(wake - now))?;
        }
        let (raw, truth) = inst.sample(k);
        span.sample(k, &truth);
        let seq = args.first_seq.wrapping_add(k as u32);
        let frame = frame_from_raw(&raw, seq, clock.device_start_ns + k * PERIOD_NS);
        spin_until(due);
        if args.jitter_us > 0.0 {
            spin_until(due + rng.random_range(0.0..=args.jitter_us * 1e3) as u64);
        }
        let fault = draw_fault(&mut rng, args);
        let bytes: Option<Vec<u8>> = match fault {
            Fault::None | Fault::Reorder => Some(frame.encode().to_vec()),
            Fault::Drop => {
                report.dropped.push(k);
                None
            }
            Fault::Corrupt => {
                let mut b = frame.encode().to_vec();
                let bit = rng.random_range(HEADER_LEN * 8..b.len() * 8);
                b[bit / 8] ^= 1 << (bit % 8);
                report.corrupted.push(k);
                Some(b)
            }
            Fault::Truncate => {
                let mut b = frame.encode().to_vec();
                let cut = rng.random_range(HEADER_LEN + 1..b.len());
                b.truncate(cut);
                report.truncated.push(k);
                Some(b)
            }
            Fault::WrongVersion => {
                report.wrong_version.push(k);
                Some(frame.encode_as_version(2).to_vec())
            }
        };
        let previous = held.take();
        match (fault, bytes, previous) {
            // A reordered frame waits for the next one (never two held at once).
            (Fault::Reorder, Some(b), None) => held = Some((k, b)),
            (f, b, p) => {
                // The held frame is reordered only if a good frame overtakes it; else it goes
                // out first, in order.
                let overtaken = f == Fault::None || f == Fault::Reorder;
                if let (Some((pk, pb)), false) = (&p, overtaken) {
                    send(&mut link, pb, *pk, &mut report)?;
                }
                if let Some(b) = b {
                    send(&mut link, &b, k, &mut report)?;
                }
                if let (Some((pk, pb)), true) = (&p, overtaken) {
                    if send(&mut link, pb, *pk, &mut report)? {
                        report.reordered.push(*pk);
                    }
                }
            }
        }
        // The flood: duplicates of the first good frame at or after its time.
        if args.flood_frames > 0 && k >= flood_k && !flooded && fault == Fault::None {
            flooded = true;
            let dup = frame.encode();
            for _ in 0..args.flood_frames {
                match link.send(&dup)? {
                    Sent::All => report.flood_frames += 1,
                    Sent::Dropped => report.flood_dropped += 1,
                    Sent::Cut => report.flood_cut += 1,
                }
            }
        }
        k += 1;
    }
    if let Some((pk, pb)) = held.take() {
        send(&mut link, &pb, pk, &mut report)?;
    }
    report.samples = k;
    // The answers to the last samples are still on their way.
    let end = now_ns() + 50_000_000;
    while now_ns() < end {
        poll_readable([link.fd()], Duration::from_millis(5))?;
        let now = now_ns();
        for f in rx.drain(&mut link)? {
            if let Frame::Command(c) = f {
                record_rtt(&mut rtt, &clock, args.first_seq, &c, k, now);
                span.command(&c, args.first_seq);
                count_commands(&mut report, &mut last_drive_v, &[f]);
            }
        }
    }
    report.host_rx = rx.counters();
    report.round_trip_us = rtt.percentiles_us();
    (
        report.tip_error_rms_um,
        report.hand_error_rms_um,
        report.commanded_samples,
    ) = span.rms_um();
    if let Some(path) = &args.report {
        let text = serde_json::to_string_pretty(&report)
            .map_err(|e| BridgeError::Io(format!("report: {e}")))?;
        std::fs::write(path, text).map_err(|e| BridgeError::Io(format!("write {path}: {e}")))?;
    }
    Ok(report)
}

/// The tip error over the samples the host commanded: from the warm-up after the first
/// sample a tracking command answered to the last one answered. Before the host runs and after
/// it stopped the stacks hold whatever they were last sent, which measures the device, not the
/// pipeline; a run summary's tip error likewise covers only its own run.
#[derive(Debug, Default)]
struct CommandedSpan {
    /// First sample summed: the warm-up after the first answered one (`None` before it).
    start_k: Option<u64>,
    /// The tip error from `start_k` through the newest sample.
    sum: TipError,
    /// The sums through each recent sample (a command answers one of the last few), and
    /// through the last sample a tracking command answered.
    recent: std::collections::VecDeque<(u64, TipError)>,
    answered: TipError,
}

/// Recent samples whose sums are kept: 2 s, far beyond any round trip worth counting.
const SPAN_RECENT: usize = 4096;

impl CommandedSpan {
    /// Sample `k` was taken.
    fn sample(&mut self, k: u64, truth: &steadytip_contract::TruthSample) {
        if self.start_k.is_some_and(|s| k >= s) {
            self.sum.add(truth);
        }
        self.recent.push_back((k, self.sum));
        if self.recent.len() > SPAN_RECENT {
            self.recent.pop_front();
        }
    }

    /// A command frame answering device seq `c.sample_seq` arrived.
    fn command(&mut self, c: &steadytip_wire::CommandFrame, first_seq: u32) {
        if c.status & (command_status::SAFE | command_status::KEEPALIVE) != 0 {
            return;
        }
        let k = u64::from(c.sample_seq.wrapping_sub(first_seq));
        let Some(&(_, through)) = self.recent.iter().rev().find(|(rk, _)| *rk == k) else {
            return;
        };
        self.start_k.get_or_insert(k + WARMUP_SAMPLES);
        if through.samples > self.answered.samples {
            self.answered = through;
        }
    }

    /// (tip error, hand error) RMS, µm, and how many samples they cover (0: too short).
    fn rms_um(&self) -> (f64, f64, u64) {
        let a = &self.answered;
        let um = |v: Option<f64>| v.unwrap_or(0.0);
        (um(a.tip_rms_um()), um(a.hand_rms_um()), a.samples)
    }
}

fn draw_fault(rng: &mut ChaCha8Rng, a: &EmulatorArgs) -> Fault {
    let u: f64 = rng.random();
    let mut edge = 0.0;
    for (p, f) in [
        (a.loss, Fault::Drop),
        (a.corrupt, Fault::Corrupt),
        (a.truncate, Fault::Truncate),
        (a.wrong_version, Fault::WrongVersion),
        (a.reorder, Fault::Reorder),
    ] {
        edge += p;
        if u < edge {
            return f;
        }
    }
    Fault::None
}

/// Send the frame of sample `k`; a frame the link could not take is listed by sample.
fn send(
    link: &mut Link,
    b: &[u8],
    k: u64,
    report: &mut EmulatorReport,
) -> Result<bool, BridgeError> {
    match link.send(b)? {
        Sent::All => {
            report.frames_sent += 1;
            Ok(true)
        }
        Sent::Dropped => {
            report.send_failed.push(k);
            Ok(false)
        }
        Sent::Cut => {
            report.send_cut.push(k);
            Ok(false)
        }
    }
}

/// Counts command frames by kind, and the largest drive step a safe frame made: from the
/// previous frame's drive (`last_drive_v`, the device's zero drive before the first).
fn count_commands(report: &mut EmulatorReport, last_drive_v: &mut [f32; 3], frames: &[Frame]) {
    for f in frames {
        if let Frame::Command(c) = f {
            report.commands += 1;
            if c.status & command_status::SAFE != 0 {
                report.safe_commands += 1;
                if c.status & command_status::KEEPALIVE == 0 {
                    for (a, b) in c.piezo_v.iter().zip(last_drive_v.iter()) {
                        report.max_safe_step_v = report.max_safe_step_v.max(f64::from(a - b).abs());
                    }
                }
            }
            *last_drive_v = c.piezo_v;
            if c.status & command_status::KEEPALIVE != 0 {
                report.keepalives += 1;
            }
        }
    }
}

/// Drive the simulated stacks from the command's arrival (device time since sample 0).
fn apply_command(
    inst: &mut Instrument,
    clock: &DeviceClock,
    c: &steadytip_wire::CommandFrame,
    arrival_mono_ns: u64,
) {
    let t_s = clock
        .device_ns(arrival_mono_ns)
        .saturating_sub(clock.device_start_ns) as f64
        * 1e-9;
    let cmd = CommandSample {
        piezo_v: c.piezo_v.map(f64::from),
        ..Default::default()
    };
    inst.apply_at(&cmd, t_s);
}

fn record_rtt(
    h: &mut Hist,
    clock: &DeviceClock,
    first_seq: u32,
    c: &steadytip_wire::CommandFrame,
    samples_taken: u64,
    now: u64,
) {
    // Safe frames are the host's own output, not an answer computed from the sample (the
    // ramp at exit names none at all).
    if c.status & (command_status::KEEPALIVE | command_status::SAFE) != 0 {
        return;
    }
    let k = u64::from(c.sample_seq.wrapping_sub(first_seq));
    if k < samples_taken {
        h.record(now.saturating_sub(clock.mono_of_sample_ns(k)));
    }
}
