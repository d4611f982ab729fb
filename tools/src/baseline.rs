//! Baselines for `steadytip latency --baseline`, measured in the same invocation as the pipeline
//! so that a noisy machine affects all three alike:
//! - the bare 2 kHz timer: the same absolute-deadline [`Ticker`] (sleep, then spin) doing
//!   nothing — the floor no chain can beat;
//! - the same five-hop chain over UDP loopback: a source ticking like the instrument, four hop
//!   processes (sensing, estimation, tremor, actuation) that forward each datagram at once, and
//!   the source's sink for the "command" — the same process count, CPU placement, payload size
//!   (a `RawSample`) and yield-after-send handoff as the iceoryx2 pipeline, only the transport
//!   differs.
//!
//! - the same five-hop chain over iceoryx2 with no stages: four hop processes that forward each
//!   `RawSample` through the pipeline's own bus (same QoS, WaitSet wake-ups, handoff) and
//!   nothing else — no stage, no guard, no shell. Against the pipeline it prices the stages
//!   and shells; against UDP, the transport.
//!
//! - the steadiness of each CPU: a fixed piece of work timed at the 2 kHz pace on each CPU in
//!   turn ([`cpu_steadiness`]). On a dedicated core every repetition takes the same time; on a
//!   shared host the other tenants slow some down, and a chain on that CPU slows with them.
//!
//! A deadline miss is the same for every chain: its last hop published more than one period
//! after the sample was due (for the bare timer: it woke that late).

use crate::CliError;
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use steadytip_contract::{flags, RawSample, PERIOD_NS, STAGES};
use steadytip_runtime::clock::{now_ns, Ticker};
use steadytip_runtime::hist::Hist;
use steadytip_runtime::{wait_loop, Bus, ClockMode, Role, RuntimeError, Wake};

/// Bytes of every datagram: the size of the first hop's payload.
const PACKET_BYTES: usize = std::mem::size_of::<RawSample>();
/// Stamps carried in a datagram: seq, t_sample_ns, one publish time per stage.
const STAMPS: usize = 2 + STAGES;
/// A datagram this short tells a hop to pass it on and exit.
const STOP_BYTES: usize = 1;

/// What one chain measured.
#[derive(Debug, Clone, Default)]
pub struct ChainHists {
    pub samples: u64,
    pub end_to_end: Hist,
    /// Wake-up lateness of the source's timer.
    pub timer_late: Hist,
    /// `hops[i]`: publish of stage i+1 minus publish of stage i.
    pub hops: Vec<Hist>,
    pub deadline_misses: u64,
}

/// A repetition of the fixed work counts as slowed when it takes this much longer than the
/// median: well above the few-% spread of a core running at one speed.
pub const SLOW_FACTOR: f64 = 1.25;

/// How steadily one CPU runs: the fixed work's duration, and the share of repetitions slowed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CpuSteadiness {
    pub cpu: usize,
    pub work_us: steadytip_runtime::hist::Percentiles,
    /// Repetitions that took more than [`SLOW_FACTOR`] × the median.
    pub slowed_fraction: f64,
}

/// Time a fixed piece of work (3000 dependent floating-point multiply-adds, ~10 µs here at full
/// speed; no memory, no system call) `repetitions` times on each CPU in turn, sleeping 0.2 ms
/// between repetitions as a stage does between samples. Run before the chains, with nothing
/// of the pipeline's on the CPUs, it shows what the host takes: a repetition slowed by 1.5× here is a
/// sample whose every hop is slowed alike.
pub fn cpu_steadiness(repetitions: u64) -> Vec<CpuSteadiness> {
    (0..steadytip_runtime::rt::cpu_count())
        .filter_map(|cpu| {
            std::thread::spawn(move || {
                // A CPU this process may not run on is left out, not measured elsewhere.
                steadytip_runtime::rt::pin_to_cpu(cpu).ok()?;
                let mut durations = Vec::with_capacity(repetitions as usize);
                let mut x = 1.0_f64;
                for _ in 0..repetitions {
                    let t0 = now_ns();
                    for _ in 0..3000 {
                        x = std::hint::black_box(x * 1.000_000_1 + 1e-9);
                    }
                    durations.push(now_ns().saturating_sub(t0));
                    std::thread::sleep(Duration::from_micros(200));
                }
                let mut h = Hist::default();
                for d in &durations {
                    h.record(*d);
                }
                let median_ns = h.quantile_ns(0.5) as f64;
                let slowed = durations
                    .iter()
                    .filter(|d| **d as f64 > SLOW_FACTOR * median_ns)
                    .count();
                Some(CpuSteadiness {
                    cpu,
                    work_us: h.percentiles_us(),
                    slowed_fraction: slowed as f64 / durations.len().max(1) as f64,
                })
            })
            .join()
            .ok()
            .flatten()
        })
        .collect()
}

impl ChainHists {
    /// One sample that reached the end of the chain: sampled at `t_sample_ns`, published by
    /// each stage at `t_pub_ns`.
    fn record(&mut self, t_sample_ns: u64, t_pub_ns: &[u64]) {
        let t_cmd = t_pub_ns[STAGES - 1];
        self.end_to_end.record(t_cmd.saturating_sub(t_sample_ns));
        if t_cmd > t_sample_ns + PERIOD_NS {
            self.deadline_misses += 1;
        }
        for i in 1..STAGES {
            self.hops[i - 1].record(t_pub_ns[i].saturating_sub(t_pub_ns[i - 1]));
        }
    }
}

/// Run the 2 kHz ticker alone for `samples` ticks on `cpu`.
pub fn bare_timer(samples: u64, cpu: Option<usize>, spin_ns: u64) -> ChainHists {
    let (tx, rx) = std::sync::mpsc::channel();
    // A thread of its own so the pinning does not stay on the caller.
    std::thread::spawn(move || {
        steadytip_runtime::rt::setup(cpu, false);
        let mut t = Ticker::new(now_ns() + 2_000_000, PERIOD_NS);
        t.spin_ns = spin_ns;
        let mut h = ChainHists {
            samples,
            ..Default::default()
        };
        for k in 0..samples {
            let (late, ()) = t.wait_with(k, || {});
            h.timer_late.record(late);
            h.end_to_end.record(late);
            if late > PERIOD_NS {
                h.deadline_misses += 1;
            }
        }
        let _ = tx.send(h);
    });
    rx.recv().unwrap_or_default()
}

fn encode(stamps: &[u64; STAMPS], buf: &mut [u8; PACKET_BYTES]) {
    for (i, s) in stamps.iter().enumerate() {
        buf[i * 8..i * 8 + 8].copy_from_slice(&s.to_le_bytes());
    }
}

fn decode(buf: &[u8]) -> Option<[u64; STAMPS]> {
    if buf.len() < STAMPS * 8 {
        return None;
    }
    let mut s = [0u64; STAMPS];
    for (i, v) in s.iter_mut().enumerate() {
        *v = u64::from_le_bytes(buf[i * 8..i * 8 + 8].try_into().ok()?);
    }
    Some(s)
}

fn io(what: &str, e: std::io::Error) -> CliError {
    CliError::Io(format!("udp baseline: {what}: {e}"))
}

/// One hop process: receive on `listen`, stamp stage `stage`, send to `forward`, yield.
/// The hop binary, `steadytip-hop`, installed beside this executable.
fn hop_exe() -> Result<std::path::PathBuf, CliError> {
    let exe = std::env::current_exe().map_err(|e| io("current_exe", e))?;
    let hop = exe.with_file_name("steadytip-hop");
    if !hop.exists() {
        return Err(CliError::Io(format!(
            "{}: not found (it is built with steadytip: `cargo build --release -p steadytip`)",
            hop.display()
        )));
    }
    Ok(hop)
}

pub fn hop(listen: &str, forward: &str, stage: usize, cpu: Option<usize>) -> Result<(), CliError> {
    steadytip_runtime::rt::setup(cpu, false);
    let s = UdpSocket::bind(listen).map_err(|e| io(listen, e))?;
    let forward: std::net::SocketAddr = forward
        .parse()
        .map_err(|e| CliError::Usage(format!("--forward {forward}: {e}")))?;
    // The hop must not outlive a source that died without sending stop.
    s.set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| io("timeout", e))?;
    let mut buf = [0u8; PACKET_BYTES];
    loop {
        // Not connected: a connected UDP socket only accepts datagrams from its peer, and
        // the datagrams come from the previous hop.
        let n = s.recv(&mut buf).map_err(|e| io("recv", e))?;
        if n == STOP_BYTES {
            let _ = s.send_to(&buf[..n], forward);
            return Ok(());
        }
        if let Some(mut stamps) = decode(&buf[..n]) {
            if stage < STAGES {
                stamps[2 + stage] = now_ns();
            }
            let mut out = [0u8; PACKET_BYTES];
            encode(&stamps, &mut out);
            // A send refused (the next hop not bound yet, during the probes) is a lost
            // sample, counted as a miss by the sink; not a reason to stop.
            let _ = s.send_to(&out, forward);
            std::thread::yield_now();
        }
    }
}

struct Hops(Vec<Child>);

impl Drop for Hops {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The five-hop chain over UDP loopback for `samples` samples.
pub fn udp_chain(samples: u64, cpu: Option<usize>, spin_ns: u64) -> Result<ChainHists, CliError> {
    let sink = UdpSocket::bind("127.0.0.1:0").map_err(|e| io("bind sink", e))?;
    let source = UdpSocket::bind("127.0.0.1:0").map_err(|e| io("bind source", e))?;
    // Ports for the four hops: bind to port 0 to learn free ones, then hand them over.
    let mut ports = Vec::new();
    for _ in 0..4 {
        let s = UdpSocket::bind("127.0.0.1:0").map_err(|e| io("bind", e))?;
        ports.push(s.local_addr().map_err(|e| io("addr", e))?.to_string());
    }
    let sink_addr = sink.local_addr().map_err(|e| io("addr", e))?.to_string();
    let exe = hop_exe()?;
    let mut hops = Hops(Vec::new());
    for i in 0..4 {
        let forward = if i == 3 { &sink_addr } else { &ports[i + 1] };
        let mut c = Command::new(&exe);
        c.args(["udp", "--listen", &ports[i], "--forward", forward])
            .args(["--stage", &(i + 1).to_string()])
            .stdout(Stdio::null());
        if let Some(cpu) = cpu {
            c.args(["--cpu", &cpu.to_string()]);
        }
        hops.0.push(c.spawn().map_err(|e| io("spawn hop", e))?);
    }
    source.connect(&ports[0]).map_err(|e| io("connect", e))?;
    // Let the hops bind before the first datagram (an unbound port drops it).
    let mut ready = false;
    let mut buf = [0u8; PACKET_BYTES];
    sink.set_read_timeout(Some(Duration::from_millis(20)))
        .map_err(|e| io("timeout", e))?;
    for _ in 0..250 {
        let probe = [u64::MAX; STAMPS];
        encode(&probe, &mut buf);
        let _ = source.send(&buf);
        if sink.recv(&mut buf).is_ok() {
            ready = true;
            break;
        }
    }
    if !ready {
        return Err(CliError::Io(
            "udp baseline: the hop processes did not answer within 5 s".into(),
        ));
    }
    // Drain probes still in flight.
    while sink.recv(&mut buf).is_ok() {}
    sink.set_read_timeout(Some(Duration::from_secs(2)))
        .map_err(|e| io("timeout", e))?;
    let collector = std::thread::spawn(move || {
        steadytip_runtime::rt::setup(cpu, false);
        let mut h = ChainHists {
            samples,
            hops: vec![Hist::default(); STAGES - 1],
            ..Default::default()
        };
        let mut buf = [0u8; PACKET_BYTES];
        let mut got = 0u64;
        while let Ok(n) = sink.recv(&mut buf) {
            if n == STOP_BYTES {
                break;
            }
            let Some(s) = decode(&buf[..n]) else { continue };
            if s[0] == u64::MAX {
                continue;
            }
            got += 1;
            h.record(s[1], &s[2..2 + STAGES]);
        }
        // A sample that never arrived missed its deadline too.
        h.deadline_misses += samples.saturating_sub(got);
        h
    });
    let producer = std::thread::spawn(move || {
        steadytip_runtime::rt::setup(cpu, false);
        let mut t = Ticker::new(now_ns() + 2_000_000, PERIOD_NS);
        t.spin_ns = spin_ns;
        let mut late = Hist::default();
        let mut buf = [0u8; PACKET_BYTES];
        for k in 0..samples {
            late.record(t.wait_with(k, || {}).0);
            let mut stamps = [0u64; STAMPS];
            stamps[0] = k;
            stamps[1] = t.due_ns(k);
            stamps[2] = now_ns();
            encode(&stamps, &mut buf);
            let _ = source.send(&buf);
            std::thread::yield_now();
        }
        let _ = source.send(&[0u8; STOP_BYTES]);
        late
    });
    let late = producer
        .join()
        .map_err(|_| CliError::Io("udp baseline: source thread panicked".into()))?;
    let mut h = collector
        .join()
        .map_err(|_| CliError::Io("udp baseline: sink thread panicked".into()))?;
    h.timer_late = late;
    for c in &mut hops.0 {
        let _ = c.wait();
    }
    hops.0.clear();
    Ok(h)
}

fn bus_err(e: RuntimeError) -> CliError {
    CliError::Io(format!("iceoryx2 baseline: {e}"))
}

/// Channel `i` of the iceoryx2 baseline chain: the source publishes `hop0`, hop `s` forwards
/// `hop{s-1}` to `hop{s}`, the sink reads `hop4`.
fn hop_channel(i: usize) -> String {
    format!("hop{i}")
}

/// A marker `seq` for the probes that find the chain connected.
const PROBE_SEQ: u64 = u64::MAX;

/// One hop process of the iceoryx2 baseline: receive, stamp stage `stage`, send (the bus
/// yields after it). Exits after forwarding the end-of-run sample, on a signal, or after 5 s
/// without data (a source that died).
pub fn ipc_hop(instance: &str, stage: usize, cpu: Option<usize>) -> Result<(), CliError> {
    if !(1..STAGES).contains(&stage) {
        return Err(CliError::Usage(format!(
            "--stage {stage}: must be 1..{}",
            STAGES - 1
        )));
    }
    steadytip_runtime::rt::setup(cpu, false);
    let mut bus =
        Bus::open(instance, &format!("hop{stage}"), ClockMode::Realtime).map_err(bus_err)?;
    bus.set_handoff(true);
    let input = bus
        .input::<RawSample>(&hop_channel(stage - 1), Role::Stage)
        .map_err(bus_err)?;
    let output = bus
        .output::<RawSample>(&hop_channel(stage))
        .map_err(bus_err)?;
    let mut idle = 0;
    wait_loop(&input, Duration::from_millis(50), |wake| {
        idle = if wake == Wake::Timeout { idle + 1 } else { 0 };
        while let Some(mut s) = input.recv()? {
            s.header.t_pub_ns[stage] = now_ns();
            output.send(&s)?;
            if s.header.flags & flags::END_OF_RUN != 0 {
                return Ok(false);
            }
        }
        Ok(wake != Wake::Signal && idle < 100)
    })
    .map_err(bus_err)
}

/// The five-hop chain over iceoryx2, no stages, for `samples` samples.
pub fn ipc_chain(samples: u64, cpu: Option<usize>, spin_ns: u64) -> Result<ChainHists, CliError> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let instance = format!("ipcbaseline{}", std::process::id());
    let exe = hop_exe()?;
    let mut hops = Hops(Vec::new());
    for stage in 1..STAGES {
        let mut c = Command::new(&exe);
        c.args(["ipc", "--instance", &instance])
            .args(["--stage", &stage.to_string()])
            .stdout(Stdio::null());
        if let Some(cpu) = cpu {
            c.args(["--cpu", &cpu.to_string()]);
        }
        hops.0.push(c.spawn().map_err(|e| io("spawn hop", e))?);
    }
    let connected = Arc::new(AtomicBool::new(false));
    let sink_connected = connected.clone();
    let sink_instance = instance.clone();
    let collector = std::thread::spawn(move || -> Result<ChainHists, CliError> {
        steadytip_runtime::rt::setup(cpu, false);
        let bus = Bus::open(&sink_instance, "sink", ClockMode::Realtime).map_err(bus_err)?;
        let input = bus
            .input::<RawSample>(&hop_channel(STAGES - 1), Role::Stage)
            .map_err(bus_err)?;
        let mut h = ChainHists {
            samples,
            hops: vec![Hist::default(); STAGES - 1],
            ..Default::default()
        };
        let (mut got, mut idle) = (0u64, 0);
        wait_loop(&input, Duration::from_millis(50), |wake| {
            idle = if wake == Wake::Timeout { idle + 1 } else { 0 };
            while let Some(s) = input.recv()? {
                let hd = s.header;
                if hd.seq == PROBE_SEQ {
                    sink_connected.store(true, Ordering::Release);
                    continue;
                }
                if hd.flags & flags::END_OF_RUN != 0 {
                    return Ok(false);
                }
                got += 1;
                h.record(hd.t_sample_ns, &hd.t_pub_ns);
            }
            // 5 s of silence: the chain is broken; what did not arrive counts as missed.
            Ok(idle < 100)
        })
        .map_err(bus_err)?;
        h.deadline_misses += samples.saturating_sub(got);
        Ok(h)
    });
    let producer = std::thread::spawn(move || -> Result<Hist, CliError> {
        steadytip_runtime::rt::setup(cpu, false);
        let mut bus = Bus::open(&instance, "source", ClockMode::Realtime).map_err(bus_err)?;
        bus.set_handoff(true);
        let out = bus.output::<RawSample>(&hop_channel(0)).map_err(bus_err)?;
        let mut probe = RawSample::default();
        probe.header.seq = PROBE_SEQ;
        // Until every hop and the sink are connected (a subscriber sees no earlier sample).
        for _ in 0..250 {
            out.send(&probe).map_err(bus_err)?;
            std::thread::sleep(Duration::from_millis(20));
            if connected.load(Ordering::Acquire) {
                break;
            }
        }
        if !connected.load(Ordering::Acquire) {
            return Err(CliError::Io(
                "iceoryx2 baseline: the hop processes did not connect within 5 s".into(),
            ));
        }
        let mut t = Ticker::new(now_ns() + 2_000_000, PERIOD_NS);
        t.spin_ns = spin_ns;
        let mut late = Hist::default();
        let mut s = RawSample::default();
        for k in 0..samples {
            late.record(t.wait_with(k, || {}).0);
            s.header.seq = k;
            s.header.t_sample_ns = t.due_ns(k);
            s.header.t_pub_ns = [0; STAGES];
            s.header.t_pub_ns[0] = now_ns();
            out.send(&s).map_err(bus_err)?;
        }
        s.header.flags = flags::END_OF_RUN;
        out.send(&s).map_err(bus_err)?;
        Ok(late)
    });
    let late = producer
        .join()
        .map_err(|_| CliError::Io("iceoryx2 baseline: source thread panicked".into()))??;
    let mut h = collector
        .join()
        .map_err(|_| CliError::Io("iceoryx2 baseline: sink thread panicked".into()))??;
    h.timer_late = late;
    for c in &mut hops.0 {
        let _ = c.wait();
    }
    hops.0.clear();
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_round_trip_and_short_datagrams_are_refused() {
        let s: [u64; STAMPS] = std::array::from_fn(|i| i as u64 * 1_000_003);
        let mut b = [0u8; PACKET_BYTES];
        encode(&s, &mut b);
        assert_eq!(decode(&b), Some(s));
        assert_eq!(decode(&b[..STAMPS * 8 - 1]), None);
    }

    #[test]
    fn the_bare_timer_is_never_early_and_counts_every_tick() {
        let h = bare_timer(200, None, steadytip_runtime::clock::DEFAULT_SPIN_NS);
        assert_eq!(h.samples, 200);
        assert_eq!(h.end_to_end.count, 200);
    }
}
