//! SVG plots of an identification: residual against the regressor that explained it, residual
//! spectra before/after, autocorrelation with the 95 % band.

use super::Identification;
use crate::AnalysisError;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

fn perr(path: &Path) -> impl Fn(String) -> AnalysisError + '_ {
    move |e| AnalysisError::Plot {
        path: path.to_path_buf(),
        reason: e,
    }
}

fn bounds(pts: impl Iterator<Item = (f64, f64)>) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let px = ((x1 - x0) * 0.05).max(1e-300);
    let py = ((y1 - y0) * 0.05).max(1e-300);
    (x0 - px, x1 + px, y0 - py, y1 + py)
}

/// Residual (before the step) against the step's fitted contribution.
pub fn scatter(path: &Path, title: &str, pts: &[(f64, f64)]) -> Result<(), AnalysisError> {
    let e = perr(path);
    let (x0, x1, y0, y1) = bounds(pts.iter().copied());
    let root = SVGBackend::new(path, (800, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut ch = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|x| e(x.to_string()))?;
    ch.configure_mesh()
        .x_desc("fitted contribution of the effect")
        .y_desc("residual before the step")
        .y_label_formatter(&|v| format!("{v:.2e}"))
        .x_label_formatter(&|v| format!("{v:.2e}"))
        .draw()
        .map_err(|x| e(x.to_string()))?;
    ch.draw_series(
        pts.iter()
            .map(|p| Circle::new(*p, 2, RGBColor(31, 119, 180).mix(0.5).filled())),
    )
    .map_err(|x| e(x.to_string()))?;
    ch.draw_series(LineSeries::new(
        vec![(x0.max(y0), x0.max(y0)), (x1.min(y1), x1.min(y1))],
        RED.stroke_width(1),
    ))
    .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

/// Residual amplitude spectra before and after, log scale.
pub fn spectra(
    path: &Path,
    before: &[(f64, f64)],
    after: &[(f64, f64)],
) -> Result<(), AnalysisError> {
    let e = perr(path);
    let pos = |s: &[(f64, f64)]| -> Vec<(f64, f64)> {
        s.iter()
            .copied()
            .filter(|p| p.0 > 0.0 && p.1 > 0.0 && p.1.is_finite())
            .collect()
    };
    let (b, a) = (pos(before), pos(after));
    if b.is_empty() {
        return Err(e("empty spectrum".into()));
    }
    let (x0, x1, _, _) = bounds(b.iter().chain(&a).copied());
    let y0 = b.iter().chain(&a).map(|p| p.1).fold(f64::MAX, f64::min) / 2.0;
    let y1 = b.iter().chain(&a).map(|p| p.1).fold(f64::MIN, f64::max) * 2.0;
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut ch = ChartBuilder::on(&root)
        .caption("validation residual spectrum", ("sans-serif", 18))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(x0.max(1e-6)..x1, (y0..y1).log_scale())
        .map_err(|x| e(x.to_string()))?;
    ch.configure_mesh()
        .x_desc("frequency (Hz)")
        .y_desc("RMS amplitude per bin")
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .draw()
        .map_err(|x| e(x.to_string()))?;
    for (s, c, l) in [
        (&b, RGBColor(214, 39, 40), "before"),
        (&a, RGBColor(31, 119, 180), "after"),
    ] {
        ch.draw_series(LineSeries::new(s.iter().copied(), c.stroke_width(1)))
            .map_err(|x| e(x.to_string()))?
            .label(l)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

/// Autocorrelation of the residual before and after, with the ±1.96/√N band.
pub fn autocorrelation(
    path: &Path,
    before: &[f64],
    after: &[f64],
    n: usize,
) -> Result<(), AnalysisError> {
    let e = perr(path);
    let band = 1.96 / (n as f64).sqrt();
    let l = before.len().max(after.len()) as f64;
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut ch = ChartBuilder::on(&root)
        .caption(
            "validation residual autocorrelation (dashed: 95 % band)",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..l, -1.05..1.05)
        .map_err(|x| e(x.to_string()))?;
    ch.configure_mesh()
        .x_desc("lag (samples)")
        .y_desc("autocorrelation")
        .draw()
        .map_err(|x| e(x.to_string()))?;
    for (s, c, lab) in [
        (before, RGBColor(214, 39, 40), "before"),
        (after, RGBColor(31, 119, 180), "after"),
    ] {
        ch.draw_series(LineSeries::new(
            s.iter().enumerate().map(|(k, v)| (k as f64, *v)),
            c.stroke_width(2),
        ))
        .map_err(|x| e(x.to_string()))?
        .label(lab)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    for b in [band, -band] {
        ch.draw_series(DashedLineSeries::new(
            vec![(0.0, b), (l, b)],
            6,
            4,
            BLACK.into(),
        ))
        .map_err(|x| e(x.to_string()))?;
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

/// Writes every plot into `dir`; returns the files.
pub fn write_all(dir: &Path, id: &Identification) -> Result<Vec<PathBuf>, AnalysisError> {
    let mut out = vec![];
    for (i, s) in id.steps.iter().enumerate() {
        let p = dir.join(format!("step{}_{}.svg", i + 1, s.effect));
        scatter(
            &p,
            &format!("step {}: {} ({})", i + 1, s.effect, id.output),
            &s.scatter,
        )?;
        out.push(p);
    }
    let p = dir.join("spectra.svg");
    spectra(&p, &id.initial.spectrum, &id.final_diagnostics.spectrum)?;
    out.push(p);
    let p = dir.join("autocorrelation.svg");
    autocorrelation(
        &p,
        &id.initial.acf,
        &id.final_diagnostics.acf,
        id.n_validation,
    )?;
    out.push(p);
    Ok(out)
}
