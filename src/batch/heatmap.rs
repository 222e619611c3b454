//! The heatmaps of `rig sweep` (PNG and SVG): the verdict and the RMS position error
//! over the sweep's two heatmap axes, one panel per controller (and compensation), each
//! square over every other axis (the share of tracked cells; the worst RMS error of
//! the tracked ones). They are drawn from plain data, a [`Grid`], which the matrix
//! fills.

use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// What a heatmap shows: the results of a sweep over two axes, one panel per
/// controller (and compensation).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// The names of the x and y axes.
    pub axes: [String; 2],
    pub panels: Vec<String>,
    pub xs: Vec<String>,
    pub ys: Vec<String>,
    /// `[panel][y][x]`: (tracked, cells, worst RMS position error of the tracked).
    pub cells: Vec<Vec<Vec<(usize, usize, f64)>>>,
}

/// Writes DIR/verdict.{png,svg} and DIR/rms.{png,svg}.
pub fn draw(grid: &Grid, out: &Path) -> anyhow::Result<()> {
    crate::batch::report::register_font()?;
    let cols = grid.panels.len().clamp(1, 3);
    let rows = grid.panels.len().div_ceil(cols).max(1);
    let size = (460 * cols as u32, 400 * rows as u32 + 40);
    for which in [Which::Verdict, Which::Rms] {
        let png = out.join(format!("{}.png", which.name()));
        panels(BitMapBackend::new(&png, size).into_drawing_area(), which, grid, cols)
            .with_context(|| format!("drawing {}", png.display()))?;
        let svg = out.join(format!("{}.svg", which.name()));
        panels(SVGBackend::new(&svg, size).into_drawing_area(), which, grid, cols)
            .with_context(|| format!("drawing {}", svg.display()))?;
    }
    Ok(())
}

#[derive(Clone, Copy)]
enum Which {
    Verdict,
    Rms,
}

impl Which {
    fn name(self) -> &'static str {
        match self {
            Which::Verdict => "verdict",
            Which::Rms => "rms",
        }
    }
}

const TRACKED: RGBColor = RGBColor(44, 160, 44);
const DIVERGED: RGBColor = RGBColor(214, 39, 40);
const EMPTY: RGBColor = RGBColor(230, 230, 230);

fn mix(a: RGBColor, b: RGBColor, t: f64) -> RGBColor {
    let l = |x: u8, y: u8| (x as f64 + (y as f64 - x as f64) * t).round() as u8;
    RGBColor(l(a.0, b.0), l(a.1, b.1), l(a.2, b.2))
}

/// A perceptually ordered ramp (viridis' ends and middle), t in [0, 1].
fn ramp(t: f64) -> RGBColor {
    let stops = [
        RGBColor(68, 1, 84),
        RGBColor(59, 82, 139),
        RGBColor(33, 145, 140),
        RGBColor(94, 201, 98),
        RGBColor(253, 231, 37),
    ];
    let t = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (t.floor() as usize).min(stops.len() - 2);
    mix(stops[i], stops[i + 1], t - i as f64)
}

fn panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    which: Which,
    grid: &Grid,
    cols: usize,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let [xa, ya] = &grid.axes;
    // The RMS colour scale: log10 over every tracked square of every panel.
    let rms: Vec<f64> = grid.cells.iter().flatten().flatten().filter(|c| c.0 > 0).map(|c| c.2.max(1e-6)).collect();
    let (lo, hi) = rms.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(*v), h.max(*v)));
    let (llo, lhi) = (lo.log10(), hi.log10().max(lo.log10() + 1e-9));
    let title = match which {
        Which::Verdict => "tracked share (green: every cell tracked, red: none)".to_owned(),
        Which::Rms => format!(
            "worst RMS position error of the tracked cells, log scale {:.2} cm (purple) to {:.2} cm (yellow); red: none tracked",
            lo * 100.0,
            hi * 100.0
        ),
    };
    let (head, body) = root.split_vertically(40);
    head.draw_text(&title, &("sans-serif", 17).into_font().color(&BLACK), (12, 12)).map_err(|e| anyhow!("{e}"))?;
    let rows = grid.panels.len().div_ceil(cols).max(1);
    let areas = body.split_evenly((rows, cols));
    for (p, area) in areas.iter().enumerate().take(grid.panels.len()) {
        let (nx, ny) = (grid.xs.len() as u32, grid.ys.len() as u32);
        let mut chart = ChartBuilder::on(area)
            .caption(&grid.panels[p], ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d((0..nx.max(1) - 1).into_segmented(), (0..ny.max(1) - 1).into_segmented())
            .map_err(|e| anyhow!("{e}"))?;
        let (xs, ys) = (&grid.xs, &grid.ys);
        let label = |v: &SegmentValue<u32>, names: &[String]| match v {
            SegmentValue::CenterOf(i) => names.get(*i as usize).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(xa.as_str())
            .y_desc(ya.as_str())
            .x_labels(nx as usize)
            .y_labels(ny as usize)
            .x_label_formatter(&|v| label(v, xs))
            .y_label_formatter(&|v| label(v, ys))
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let squares = grid.cells[p].iter().enumerate().flat_map(|(y, row)| {
            row.iter().enumerate().map(move |(x, &(tracked, n, worst))| {
                let color = match (which, n) {
                    (_, 0) => EMPTY,
                    (Which::Verdict, n) => mix(DIVERGED, TRACKED, tracked as f64 / n as f64),
                    (Which::Rms, _) if tracked == 0 => DIVERGED,
                    (Which::Rms, _) => ramp((worst.max(1e-6).log10() - llo) / (lhi - llo)),
                };
                let (x, y) = (x as u32, y as u32);
                Rectangle::new(
                    [
                        (SegmentValue::Exact(x), SegmentValue::Exact(y)),
                        (SegmentValue::Exact(x + 1), SegmentValue::Exact(y + 1)),
                    ],
                    color.filled(),
                )
            })
        });
        chart.draw_series(squares).map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
