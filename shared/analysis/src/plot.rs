//! Log-log Allan deviation plot as SVG (plotters' SVG backend: text is written as SVG `<text>`
//! elements and laid out with plotters' built-in size estimate, so no font files are needed).

use crate::allan::{AllanPoint, NoiseTerms};
use crate::AnalysisError;
use plotters::prelude::*;
use std::path::Path;

/// One curve of the plot.
pub struct AllanCurve<'a> {
    pub label: &'a str,
    pub points: &'a [AllanPoint],
    /// If given, the white-noise (slope −½) and rate-random-walk (slope +½) lines and the bias
    /// instability floor are drawn dashed in the curve's colour.
    pub terms: Option<NoiseTerms>,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Writes the curves to `path` (SVG, 900 × 600), log τ against log σ.
pub fn plot_allan(
    path: &Path,
    title: &str,
    y_label: &str,
    curves: &[AllanCurve<'_>],
) -> Result<(), AnalysisError> {
    let err = |e: String| AnalysisError::Plot {
        path: path.to_path_buf(),
        reason: e,
    };
    let all: Vec<&AllanPoint> = curves
        .iter()
        .flat_map(|c| c.points.iter())
        .filter(|p| p.adev > 0.0 && p.adev.is_finite())
        .collect();
    if all.is_empty() {
        return Err(err("no positive Allan deviation to plot".into()));
    }
    let (mut t0, mut t1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &all {
        t0 = t0.min(p.tau_s);
        t1 = t1.max(p.tau_s);
        y0 = y0.min(p.adev);
        y1 = y1.max(p.adev);
    }
    // Pad by a fraction of a decade so end points are not on the frame; a single τ still
    // gets a visible range.
    let (t0, t1) = (t0 / 1.5, t1 * 1.5);
    let (y0, y1) = (y0 / 2.0, y1 * 2.0);
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d((t0..t1).log_scale(), (y0..y1).log_scale())
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("tau (s)")
        .y_desc(y_label)
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .x_label_formatter(&|v| format!("{v:.2}"))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for (i, c) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let pts: Vec<(f64, f64)> = c
            .points
            .iter()
            .filter(|p| p.adev > 0.0 && p.adev.is_finite())
            .map(|p| (p.tau_s, p.adev))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?
            .label(c.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 3, colour.filled())))
            .map_err(|e| err(e.to_string()))?;
        if let Some(t) = c.terms {
            let mut guides: Vec<Vec<(f64, f64)>> = Vec::new();
            if let Some(n) = t.white_n {
                guides.push(vec![(t0, n / t0.sqrt()), (t1, n / t1.sqrt())]);
            }
            if let Some(k) = t.rate_random_walk_k {
                guides.push(vec![
                    (t0, k * (t0 / 3.0).sqrt()),
                    (t1, k * (t1 / 3.0).sqrt()),
                ]);
            }
            if let Some(b) = t.bias_instability_b {
                let floor = b * crate::allan::BIAS_INSTABILITY_FACTOR;
                guides.push(vec![(t0, floor), (t1, floor)]);
            }
            for g in guides {
                // Clip to the frame so plotters does not draw outside the log range.
                let g: Vec<(f64, f64)> = g.into_iter().map(|(x, y)| (x, y.clamp(y0, y1))).collect();
                chart
                    .draw_series(DashedLineSeries::new(g, 6, 4, colour.mix(0.6).into()))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}
