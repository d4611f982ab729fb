//! `steadytip latency`: per-hop and end-to-end latency of a recorded or a fresh realtime run,
//! deadline misses and the 2 kHz clock's jitter; with `--baseline`, the bare timer and the same
//! chain over UDP and over iceoryx2 without stages, measured in the same invocation, and the
//! ratios.

use super::{Execute, Outcome};
use crate::baseline::{self, ChainHists};
use crate::CliError;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use steadytip_contract::RATE_HZ;
use steadytip_evaluate::latency::{LatencyHists, LatencyTail};
use steadytip_evaluate::summary;
use steadytip_launcher::supervise::{self, LaunchOptions};
use steadytip_launcher::RunConfig;
use steadytip_runtime::clock::DEFAULT_SPIN_NS;
use steadytip_runtime::hist::{Hist, Percentiles};

#[derive(clap::Args)]
pub struct LatencyArgs {
    /// Log files (MCAP segments of one run). Not with --live.
    pub files: Vec<PathBuf>,
    /// Measure a fresh realtime run of the pipeline (config from --config).
    #[arg(long)]
    pub live: bool,
    /// Seconds of each live measurement (pipeline, and each baseline).
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Run configuration for --live and for the baselines' CPU placement and timer spin.
    #[arg(long)]
    pub config: Option<String>,
    /// Also measure, in this invocation, the bare 2 kHz timer and the same five-hop chain over
    /// UDP loopback and over iceoryx2 with no stages (the pipeline's bus alone), and print the
    /// ratios (so figures hold on a noisy machine).
    #[arg(long)]
    pub baseline: bool,
    /// Write latency histograms (SVG) into this folder.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Folder of the service binaries (with --live). Default: next to this executable.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
}

/// Latency of one chain.
#[derive(Debug, Clone, Serialize)]
pub struct ChainReport {
    pub samples: u64,
    /// Sample due → last hop's publish, µs.
    pub end_to_end_us: Percentiles,
    /// Per hop, µs (absent for the bare timer).
    pub hops_us: BTreeMap<String, Percentiles>,
    /// How late the 2 kHz clock's owner published (pipeline: the instrument's `raw`; bare
    /// timer: its wake-up), µs.
    pub clock_jitter_us: Percentiles,
    /// Samples whose last hop published more than one period after the sample was due, or
    /// never.
    pub deadline_misses: u64,
    pub deadline_miss_rate: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Ratios {
    /// UDP chain p99 / pipeline p99 (end to end): > 1 means the pipeline is faster.
    pub udp_over_pipeline_p99: f64,
    pub udp_over_pipeline_p50: f64,
    /// The stage-less iceoryx2 chain's p50 / the pipeline's: what is left when the stages and
    /// their shells are taken out.
    pub ipc_over_pipeline_p50: f64,
    /// Pipeline deadline-miss rate / bare timer's (each floored at one miss so a clean run
    /// does not divide by zero).
    pub pipeline_over_timer_miss_rate: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    pub source: String,
    pub pipeline: ChainReport,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bare_timer: Option<ChainReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub udp_chain: Option<ChainReport>,
    /// The same chain over iceoryx2 with no stages (the pipeline's bus, nothing else).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ipc_chain: Option<ChainReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ratios: Option<Ratios>,
    /// The pipeline's slowest 1 % of on-time samples by the part that took the time.
    pub pipeline_tail: LatencyTail,
    /// Each CPU's steadiness, measured before the chains (`baseline::cpu_steadiness`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cpu_steadiness: Vec<baseline::CpuSteadiness>,
}

const HOPS: [&str; 4] = ["sensing", "estimation", "tremor", "actuation"];

fn chain_report(samples: u64, e2e: &Hist, hops: &[Hist], clock: &Hist, misses: u64) -> ChainReport {
    ChainReport {
        samples,
        end_to_end_us: e2e.percentiles_us(),
        hops_us: HOPS
            .iter()
            .zip(hops)
            .map(|(n, h)| (n.to_string(), h.percentiles_us()))
            .collect(),
        clock_jitter_us: clock.percentiles_us(),
        deadline_misses: misses,
        deadline_miss_rate: misses as f64 / samples.max(1) as f64,
    }
}

fn from_chain(h: &ChainHists) -> ChainReport {
    chain_report(
        h.samples,
        &h.end_to_end,
        &h.hops,
        &h.timer_late,
        h.deadline_misses,
    )
}

fn from_log(s: &summary::Summary) -> ChainReport {
    let h: &LatencyHists = &s.hists;
    // A sample with no command missed its deadline as surely as a late one.
    let unanswered = h.raw_samples.saturating_sub(h.end_to_end.count);
    chain_report(
        h.raw_samples,
        &h.end_to_end,
        &h.hops,
        &h.instrument_late,
        s.deadline_misses + unanswered,
    )
}

fn measure(a: &LatencyArgs) -> Result<(LatencyReport, Vec<(String, Hist)>), CliError> {
    if a.live != a.files.is_empty() {
        return Err(CliError::Usage(
            "give either log files or --live (not both, not neither)".into(),
        ));
    }
    if !(a.duration.is_finite() && a.duration >= 0.5 && a.duration <= 3600.0) {
        return Err(CliError::Usage(format!(
            "--duration {}: must be in 0.5..=3600 s",
            a.duration
        )));
    }
    let mut cfg = RunConfig::load(a.config.as_deref())?;
    let samples = (a.duration * RATE_HZ).round() as u64;
    let spin_ns = cfg.run.timer_spin_us * 1000;
    let spin_ns = if spin_ns == 0 {
        DEFAULT_SPIN_NS
    } else {
        spin_ns
    };
    let mut plots = Vec::new();
    // 4000 repetitions of the fixed work per CPU at the 2 kHz pace (~1 s each), before
    // any process of the pipeline runs.
    let cpu_steadiness = if a.baseline {
        baseline::cpu_steadiness(4000)
    } else {
        Vec::new()
    };
    let (bare, udp, ipc) = if a.baseline {
        let t = baseline::bare_timer(samples, cfg.run.chain_cpu, spin_ns);
        let u = baseline::udp_chain(samples, cfg.run.chain_cpu, spin_ns)?;
        let i = baseline::ipc_chain(samples, cfg.run.chain_cpu, spin_ns)?;
        plots.push(("bare-timer".to_string(), t.end_to_end.clone()));
        plots.push(("udp-chain".to_string(), u.end_to_end.clone()));
        plots.push(("ipc-chain".to_string(), i.end_to_end.clone()));
        (
            Some(from_chain(&t)),
            Some(from_chain(&u)),
            Some(from_chain(&i)),
        )
    } else {
        (None, None, None)
    };
    let (source, s) = if a.live {
        cfg.run.duration_s = a.duration;
        cfg.run.clock = steadytip_runtime::ClockMode::Realtime;
        cfg.validate()?;
        let s = supervise::run(LaunchOptions {
            config: cfg,
            record: None,
            bin_dir: a.bin_dir.clone().unwrap_or_else(supervise::default_bin_dir),
            verbose: false,
        })?;
        if let Some(f) = &s.failure {
            return Err(CliError::Io(format!("the live run failed: {f}")));
        }
        (format!("live realtime run, {} s", a.duration), s)
    } else {
        let s = summary::analyze(&a.files)?;
        let names: Vec<String> = a.files.iter().map(|f| f.display().to_string()).collect();
        (names.join(" "), s)
    };
    if s.hists.end_to_end.count == 0 {
        return Err(CliError::Input(format!(
            "{source}: no tracking commands to measure (is it a pipeline log?)"
        )));
    }
    plots.insert(0, ("pipeline".to_string(), s.hists.end_to_end.clone()));
    for (n, h) in HOPS.iter().zip(&s.hists.hops) {
        plots.push((format!("pipeline-hop-{n}"), h.clone()));
    }
    let pipeline = from_log(&s);
    let ratios = match (&bare, &udp, &ipc) {
        (Some(t), Some(u), Some(i)) => Some(Ratios {
            udp_over_pipeline_p99: u.end_to_end_us.p99 / pipeline.end_to_end_us.p99.max(1e-3),
            udp_over_pipeline_p50: u.end_to_end_us.p50 / pipeline.end_to_end_us.p50.max(1e-3),
            ipc_over_pipeline_p50: i.end_to_end_us.p50 / pipeline.end_to_end_us.p50.max(1e-3),
            pipeline_over_timer_miss_rate: pipeline.deadline_misses.max(1) as f64
                / pipeline.samples.max(1) as f64
                / (t.deadline_misses.max(1) as f64 / t.samples.max(1) as f64),
        }),
        _ => None,
    };
    Ok((
        LatencyReport {
            source,
            pipeline,
            bare_timer: bare,
            udp_chain: udp,
            ipc_chain: ipc,
            ratios,
            pipeline_tail: s.latency_tail.clone(),
            cpu_steadiness,
        },
        plots,
    ))
}

fn row(name: &str, p: &Percentiles) -> String {
    format!(
        "  {name:<22} p50 {:>7.1}  p90 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>8.1}  (n={})\n",
        p.p50, p.p90, p.p99, p.p999, p.max, p.count
    )
}

fn chain_table(name: &str, c: &ChainReport) -> String {
    let mut s = format!(
        "{name}: {} samples, deadline misses {} ({:.4} %)\n",
        c.samples,
        c.deadline_misses,
        100.0 * c.deadline_miss_rate
    );
    s += &row("end to end µs", &c.end_to_end_us);
    for (hop, p) in &c.hops_us {
        if p.count > 0 {
            s += &row(&format!("hop → {hop} µs"), p);
        }
    }
    s += &row("clock jitter µs", &c.clock_jitter_us);
    s
}

impl LatencyReport {
    pub fn table(&self) -> String {
        let mut s = format!("source: {}\n", self.source);
        s += &chain_table("pipeline (iceoryx2)", &self.pipeline);
        if let Some(line) = self.pipeline_tail.line() {
            s += &line;
        }
        if let Some(u) = &self.udp_chain {
            s += &chain_table("baseline: same chain over UDP loopback", u);
        }
        if let Some(i) = &self.ipc_chain {
            s += &chain_table("baseline: same chain over iceoryx2, no stages", i);
        }
        if let Some(t) = &self.bare_timer {
            s += &chain_table("baseline: bare 2 kHz timer", t);
        }
        for c in &self.cpu_steadiness {
            s += &format!(
                "cpu {} steadiness: fixed work p50 {:.2} µs  p90 {:.2}  p99 {:.2};  {:.1} % of \
                 repetitions slowed > {}x (the host's other tenants)\n",
                c.cpu,
                c.work_us.p50,
                c.work_us.p90,
                c.work_us.p99,
                100.0 * c.slowed_fraction,
                baseline::SLOW_FACTOR
            );
        }
        if let Some(r) = &self.ratios {
            s += &format!(
                "ratios: UDP/pipeline end-to-end p50 {:.2}x  p99 {:.2}x;  stage-less \
                 iceoryx2/pipeline p50 {:.2}x;  pipeline/timer deadline-miss rate {:.2}x\n",
                r.udp_over_pipeline_p50,
                r.udp_over_pipeline_p99,
                r.ipc_over_pipeline_p50,
                r.pipeline_over_timer_miss_rate
            );
        }
        s
    }
}

/// One SVG histogram per measured series (log-count bars over µs, up to the p99.9).
pub fn plot(dir: &Path, series: &[(String, Hist)]) -> Result<Vec<PathBuf>, CliError> {
    use plotters::prelude::*;
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Io(format!("create {}: {e}", dir.display())))?;
    let mut out = Vec::new();
    for (name, h) in series {
        if h.count == 0 {
            continue;
        }
        let path = dir.join(format!("latency-{name}.svg"));
        let hi_us = (h.quantile_ns(0.999) as f64 / 1e3 * 1.2).max(1.0);
        let bins = h.bins_ns();
        let bin_us = 1.0_f64.max(hi_us / 100.0);
        let mut counts = vec![0u64; (hi_us / bin_us).ceil() as usize + 1];
        for (v_ns, n) in bins {
            let i = ((v_ns as f64 / 1e3) / bin_us) as usize;
            if let Some(c) = counts.get_mut(i) {
                *c += n;
            }
        }
        let ymax = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 2.0;
        let draw = || -> Result<(), Box<dyn std::error::Error>> {
            let root = SVGBackend::new(&path, (800, 450)).into_drawing_area();
            root.fill(&WHITE)?;
            let p = h.percentiles_us();
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    format!(
                        "{name}: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
                        p.p50, p.p99, p.max
                    ),
                    ("sans-serif", 18),
                )
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..hi_us, (0.5..ymax).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("latency, µs")
                .y_desc("samples")
                .draw()?;
            chart.draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(
                |(i, c)| {
                    let x0 = i as f64 * bin_us;
                    Rectangle::new([(x0, 0.5), (x0 + bin_us, *c as f64)], BLUE.filled())
                },
            ))?;
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| CliError::Io(format!("plot {}: {e}", path.display())))?;
        out.push(path);
    }
    Ok(out)
}

impl Execute for LatencyArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let (rep, series) = measure(&self)?;
        if let Some(dir) = &self.plot {
            for p in plot(dir, &series)? {
                eprintln!("wrote {}", p.display());
            }
        }
        Ok(Outcome::report(&rep, rep.table()))
    }
}
