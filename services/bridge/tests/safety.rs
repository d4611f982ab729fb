//! The bridge as an instrument: the safety the simulator process applies, checked on the real
//! `steadytip-bridge` process with this test as both its device (a UDP socket) and its
//! actuation (a publisher on `command`), so each case is a few hundred milliseconds.
//!
//! - commands only from the owner: with the owner table naming another pid, none of this
//!   process's commands reach the device, and the bridge counts them foreign;
//! - a tracking command older than two periods on arrival is not sent (actuation's own safe
//!   state, flagged `STALE_INPUT`, is);
//! - a jump of the drive is cut by the motion limit;
//! - SIGTERM: the device is ramped to the safe drive (SAFE frames, bounded steps) before exit.

use std::net::UdpSocket;
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use steadytip_bridge::BridgeReport;
use steadytip_contract::{flags, CommandSample, Header, PERIOD_NS};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::{Bus, ClockMode, Output};
use steadytip_tests::*;
use steadytip_wire::frame::command_status;
use steadytip_wire::{receive_datagram, CommandFrame, Frame, RxCounters, SensorFrame};

/// The bridge's default safe drive ramp: 1000 V/s, one step per period.
const SAFE_STEP_V: f64 = 1000.0 * PERIOD_NS as f64 * 1e-9;

struct Rig {
    bridge: Child,
    device: UdpSocket,
    host: String,
    commands: Output<CommandSample>,
    _bus: Bus,
    report: std::path::PathBuf,
    /// Device seq of the next sensor frame.
    seq: u32,
    /// When each frame was sent (its sample time, the device clock being the host's).
    sent_ns: Vec<u64>,
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// The bridge on a config of its own; `owner_pid` is the pid the owner table names as
/// actuation (this process: its commands are the owner's).
fn start(dir: &Path, label: &str, owner_pid: u32) -> Rig {
    let (host, dev) = (free_port(), free_port());
    let report = dir.join(format!("{label}.json"));
    let cfg = dir.join(format!("{label}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "[bridge]\nudp_listen = \"127.0.0.1:{host}\"\nudp_device = \"127.0.0.1:{dev}\"\n\
             report_file = \"{}\"\n",
            report.display()
        ),
    )
    .unwrap();
    let owners = dir.join(format!("{label}.owners"));
    steadytip_runtime::owners::Owners::write(&owners, &[("actuation", owner_pid)]).unwrap();
    let inst = instance(label);
    // The publisher exists before the bridge subscribes; samples reach it once it has.
    let bus = Bus::open(&inst, "actuation", ClockMode::Realtime).expect("bus");
    let commands = bus
        .output::<CommandSample>("command")
        .expect("command output");
    let device = UdpSocket::bind(format!("127.0.0.1:{dev}")).unwrap();
    device
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let bridge = Command::new(bin("steadytip-bridge"))
        .args(["--instance", &inst, "--config"])
        .arg(&cfg)
        .arg("--owners")
        .arg(&owners)
        .spawn()
        .expect("bridge starts");
    let mut rig = Rig {
        bridge,
        device,
        host: format!("127.0.0.1:{host}"),
        commands,
        _bus: bus,
        report,
        seq: 0,
        sent_ns: Vec::new(),
    };
    // Its first keep-alive: the bridge's command input exists (it is opened before the loop).
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no keep-alive from the bridge");
        if rig
            .frames()
            .iter()
            .any(|f| f.status & command_status::KEEPALIVE != 0)
        {
            break;
        }
    }
    rig
}

impl Rig {
    /// Command frames the device has received so far (waits up to 50 ms for the first).
    fn frames(&mut self) -> Vec<CommandFrame> {
        let mut out = Vec::new();
        let mut buf = [0u8; 512];
        let mut c = RxCounters::default();
        while let Ok(n) = self.device.recv(&mut buf) {
            if let Ok(Frame::Command(f)) = receive_datagram(&buf[..n], &mut c) {
                out.push(f);
            }
            self.device.set_nonblocking(true).unwrap();
        }
        self.device.set_nonblocking(false).unwrap();
        out
    }

    /// One sensor frame, as a device would send it; returns its seq.
    fn sample(&mut self) -> u32 {
        let seq = self.seq;
        let now = now_ns();
        // The device clock runs with the host's (1000 s ahead): the samples of this test are
        // tens of ms apart, and the bridge's clock fit must map each to when it was sent.
        let f = SensorFrame {
            seq,
            device_time_ns: now + 1_000_000_000_000,
            tracker_handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        self.sent_ns.push(now);
        self.device.send_to(&f.encode(), &self.host).unwrap();
        self.seq += 1;
        seq
    }

    fn command(&self, seq: u32, piezo_v: [f64; 3], flags: u32) {
        let c = CommandSample {
            header: Header {
                seq: u64::from(seq),
                t_sample_ns: self.sent_ns[seq as usize],
                flags,
                ..Header::default()
            },
            piezo_v,
            tip_offset_m: [0.0; 3],
        };
        self.commands.send(&c).unwrap();
    }

    /// Frames answering samples (not keep-alives), collected for `ms`.
    fn answers(&mut self, ms: u64) -> Vec<CommandFrame> {
        let end = Instant::now() + Duration::from_millis(ms);
        let mut out = Vec::new();
        while Instant::now() < end {
            out.extend(
                self.frames()
                    .into_iter()
                    .filter(|f| f.status & command_status::KEEPALIVE == 0),
            );
        }
        out
    }

    /// SIGTERM, wait for the exit, the frames sent on the way out and the final report.
    fn stop(mut self) -> (Vec<CommandFrame>, BridgeReport) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.bridge.id() as i32, libc::SIGTERM) };
        let st = self.bridge.wait().expect("bridge exits");
        assert!(st.success(), "bridge: {st:?}");
        let frames = self.answers(100);
        let r = serde_json::from_str(&std::fs::read_to_string(&self.report).unwrap()).unwrap();
        (frames, r)
    }
}

/// A sample, its command at once (fresh), and the frame the device got for it.
fn answered(rig: &mut Rig, v: [f64; 3]) -> Vec<CommandFrame> {
    let s = rig.sample();
    std::thread::sleep(Duration::from_micros(100));
    rig.command(s, v, 0);
    rig.answers(30)
        .into_iter()
        .filter(|f| f.sample_seq == s)
        .collect()
}

/// Of the frames, the ones that are not the bridge's own safe output.
fn tracking(frames: Vec<CommandFrame>) -> Vec<CommandFrame> {
    frames
        .into_iter()
        .filter(|f| f.status & command_status::SAFE == 0)
        .collect()
}

#[test]
fn stale_commands_are_refused_jumps_are_limited_and_sigterm_leaves_the_safe_drive() {
    let dir = tempfile::tempdir().unwrap();
    let mut rig = start(dir.path(), "bsafe", std::process::id());

    // A fresh command goes out as it is (the device starts at the 0 V safe drive; 0.2 V is a
    // tip step far inside the limit).
    let got = answered(&mut rig, [0.2; 3]);
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!(got[0].piezo_v, [0.2f32; 3]);
    assert_eq!(got[0].status & command_status::SAFE, 0);

    // The same, published 3 periods after its sample: not sent.
    let s = rig.sample();
    std::thread::sleep(Duration::from_nanos(3 * PERIOD_NS));
    rig.command(s, [0.3; 3], 0);
    let got: Vec<_> = rig
        .answers(30)
        .into_iter()
        .filter(|f| f.sample_seq == s)
        .collect();
    assert!(
        got.is_empty(),
        "a stale tracking command reached the device: {got:?}"
    );

    // Actuation's safe state repeats an old header on purpose: it goes out.
    std::thread::sleep(Duration::from_nanos(3 * PERIOD_NS));
    rig.command(s, [0.2; 3], flags::STALE_INPUT | flags::HOLD);
    let got: Vec<_> = rig
        .answers(30)
        .into_iter()
        .filter(|f| f.sample_seq == s)
        .collect();
    assert_eq!(
        got.len(),
        1,
        "actuation's hold must reach the device: {got:?}"
    );
    assert_ne!(got[0].status & command_status::HOST_HOLD, 0);

    // A jump to 60 V within one period: cut to what the tip may travel (the speed budget of
    // one window, 25 µm; the full jump would be ~60 µm of tip).
    let got = tracking(answered(&mut rig, [60.0; 3]));
    assert_eq!(got.len(), 1, "{got:?}");
    let v = got[0].piezo_v;
    assert!(v.iter().all(|&x| x > 0.2 && x < 60.0), "not cut: {v:?}");
    let last_v = f64::from(v[0]);

    let (frames, r) = rig.stop();
    println!("bridge: {r:#?}");
    assert_eq!(r.stale_refused, 1, "{r:#?}");
    // The cut is counted: as a violation, or as a rejoin when the safe output went out
    // before it (the refused command's sample stayed unanswered past the host timeout).
    assert!(r.motion_limited + r.rejoin_cuts >= 1, "{r:#?}");
    assert_eq!(r.foreign_rejected, 0);
    // On SIGTERM: SAFE frames from the last drive down to the safe drive, each a bounded step.
    assert!(!frames.is_empty(), "nothing sent on the way out");
    assert!(frames.iter().all(|f| f.status & command_status::SAFE != 0));
    let mut prev = last_v;
    for f in &frames {
        let x = f64::from(f.piezo_v[0]);
        assert!((x - prev).abs() <= SAFE_STEP_V + 1e-4, "{prev} → {x}");
        prev = x;
    }
    assert_eq!(frames.last().unwrap().piezo_v, [0.0f32; 3], "{frames:?}");
    assert_eq!(r.shutdown_frames, frames.len() as u64);
}

#[test]
fn commands_from_anyone_but_the_owner_never_reach_the_device() {
    let dir = tempfile::tempdir().unwrap();
    // The owner table names pid 1 as actuation: this process is a stranger.
    let mut rig = start(dir.path(), "bforeign", 1);
    let mut reached = Vec::new();
    for _ in 0..20 {
        reached.extend(answered(&mut rig, [0.2; 3]));
    }
    assert!(
        !reached.is_empty(),
        "the host timeout should have sent safe frames"
    );
    let (_, r) = rig.stop();
    // What the device got instead is the bridge's own safe output: its samples went
    // unanswered past the host timeout.
    let tracking: Vec<_> = reached
        .iter()
        .filter(|f| f.status & command_status::SAFE == 0)
        .collect();
    assert!(
        tracking.is_empty(),
        "foreign commands reached the device: {tracking:?}"
    );
    assert_eq!(r.foreign_rejected, 20, "{r:#?}");
}
