//! The heatmaps of `rig sweep` (PNG and SVG): the verdict and the RMS position error
//! over the sweep's two heatmap axes, one panel per controller (and compensation), each
//! square over every other axis. The verdict map's squares say how many cells tracked
//! (`tracked/cells`) and are coloured by it and by how the others failed (diverged or
//! off track), with a legend; the RMS map's squares give the worst RMS position error
//! of the tracked cells, on a log colour scale drawn as a colour bar. They are drawn
//! from plain data, a [`Grid`], which the matrix fills.

use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// What a heatmap shows: the results of a sweep over two axes, one panel per
/// controller (and compensation).
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// The names of the x and y axes, as a person reads them (words and units).
    pub axes: [String; 2],
    pub panels: Vec<String>,
    pub xs: Vec<String>,
    pub ys: Vec<String>,
    /// `[panel][y][x]`.
    pub cells: Vec<Vec<Vec<Square>>>,
}

/// The cells of one square of a heatmap, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Square {
    pub tracked: usize,
    pub off_track: usize,
    pub diverged: usize,
    pub incomplete: usize,
    /// The worst RMS position error of the tracked cells (0 when none tracked).
    pub worst_rms_m: f64,
}

impl Square {
    /// Every cell of the square, whatever its outcome.
    pub fn cells(&self) -> usize {
        self.tracked + self.off_track + self.diverged + self.incomplete
    }
}

/// Writes DIR/verdict.{png,svg} and DIR/rms.{png,svg}.
pub fn draw(grid: &Grid, out: &Path) -> anyhow::Result<()> {
    crate::batch::report::register_font()?;
    let cols = grid.panels.len().clamp(1, 3);
    let rows = grid.panels.len().div_ceil(cols).max(1);
    let size = (460 * cols as u32, 400 * rows as u32 + HEAD_PX);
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

/// The height of the title and legend (or colour bar) above the panels.
const HEAD_PX: u32 = 76;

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
const OFF_TRACK: RGBColor = RGBColor(255, 150, 20);
const INCOMPLETE: RGBColor = RGBColor(120, 120, 120);
const EMPTY: RGBColor = RGBColor(230, 230, 230);
/// The RMS map's squares where no cell tracked.
const NONE_TRACKED: RGBColor = RGBColor(200, 200, 200);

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

/// The verdict map's colour of a square: green when every cell tracked; else the
/// colour of its worst failure (diverged, then incomplete, then off track) mixed with
/// green by the tracked share.
fn verdict_color(s: &Square) -> RGBColor {
    let n = s.cells();
    if n == 0 {
        return EMPTY;
    }
    let failure = if s.diverged > 0 {
        DIVERGED
    } else if s.incomplete > 0 {
        INCOMPLETE
    } else {
        OFF_TRACK
    };
    // Some tracked cells show as a clear step from none: at most 80 % of the way.
    let t = s.tracked as f64 / n as f64;
    if s.tracked == n {
        TRACKED
    } else {
        mix(failure, TRACKED, 0.8 * t)
    }
}

/// Black or white, whichever reads on `bg`.
fn ink(bg: RGBColor) -> RGBColor {
    let luma = 0.299 * bg.0 as f64 + 0.587 * bg.1 as f64 + 0.114 * bg.2 as f64;
    if luma > 140.0 {
        BLACK
    } else {
        WHITE
    }
}

/// A length in cm with two significant digits ("0.52", "2.2", "14").
fn cm(m: f64) -> String {
    let c = m * 100.0;
    if c >= 10.0 {
        format!("{c:.0}")
    } else if c >= 1.0 {
        format!("{c:.1}")
    } else {
        format!("{c:.2}")
    }
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("{e}")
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
    root.fill(&WHITE).map_err(err)?;
    let [xa, ya] = &grid.axes;
    // The RMS colour scale: log10 over every tracked square of every panel.
    let rms: Vec<f64> =
        grid.cells.iter().flatten().flatten().filter(|c| c.tracked > 0).map(|c| c.worst_rms_m.max(1e-6)).collect();
    let (lo, hi) = rms.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(*v), h.max(*v)));
    let (llo, lhi) = if rms.is_empty() { (-2.0, -1.0) } else { (lo.log10(), hi.log10().max(lo.log10() + 1e-9)) };
    let (head, body) = root.split_vertically(HEAD_PX);
    let text = |s: &str, size: u32, at: (i32, i32)| -> anyhow::Result<()> {
        head.draw_text(s, &("sans-serif", size).into_font().color(&BLACK), at).map_err(err)
    };
    match which {
        Which::Verdict => {
            text("Verdict: tracked cells of each square's cells (over every other axis)", 17, (12, 10))?;
            let items = [
                (TRACKED, "all tracked"),
                (DIVERGED, "some diverged"),
                (OFF_TRACK, "some off track (bounded, outside the tolerance), none diverged"),
                (INCOMPLETE, "some incomplete"),
            ];
            let mut x = 12;
            for (color, label) in items {
                head.draw(&Rectangle::new([(x, 40), (x + 16, 56)], color.filled())).map_err(err)?;
                text(label, 13, (x + 22, 42))?;
                x += 22 + (6.2 * label.len() as f64) as i32 + 24;
            }
            text("a mix with green: some of the square tracked (the greener, the more)", 12, (12, 61))?;
        }
        Which::Rms => {
            text("Worst RMS position error of the tracked cells (cm, log scale); grey: none tracked", 17, (12, 10))?;
            // The colour bar: 300 px from lo to hi, ticks at its ends and the decades.
            let (x0, w, y0) = (40i32, 300i32, 38i32);
            for i in 0..w {
                let c = ramp(i as f64 / (w - 1) as f64);
                head.draw(&Rectangle::new([(x0 + i, y0), (x0 + i + 1, y0 + 14)], c.filled())).map_err(err)?;
            }
            head.draw(&Rectangle::new([(x0, y0), (x0 + w, y0 + 14)], BLACK.stroke_width(1))).map_err(err)?;
            let at = |l: f64| x0 + ((l - llo) / (lhi - llo) * (w - 1) as f64).round() as i32;
            let mut ticks = vec![llo, lhi];
            let mut d = llo.ceil();
            while d < lhi {
                if (at(d) - at(llo)).abs() > 30 && (at(lhi) - at(d)).abs() > 30 {
                    ticks.push(d);
                }
                d += 1.0;
            }
            for l in ticks {
                let x = at(l);
                head.draw(&PathElement::new(vec![(x, y0 + 14), (x, y0 + 19)], BLACK)).map_err(err)?;
                let style = ("sans-serif", 12).into_font().color(&BLACK).pos(Pos::new(HPos::Center, VPos::Top));
                head.draw(&Text::new(cm(10f64.powf(l)), (x, y0 + 21), style)).map_err(err)?;
            }
            head.draw(&Rectangle::new([(x0 + w + 30, y0), (x0 + w + 46, y0 + 14)], NONE_TRACKED.filled()))
                .map_err(err)?;
            text("none tracked", 13, (x0 + w + 52, y0 + 1))?;
        }
    }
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
            .map_err(err)?;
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
            .map_err(err)?;
        // The label's size follows the square's width in pixels.
        let square_px = chart.plotting_area().get_pixel_range().0.len() as f64 / nx.max(1) as f64;
        let size = (square_px / 3.2).clamp(7.0, 14.0);
        let mut squares = Vec::new();
        let mut labels = Vec::new();
        for (y, row) in grid.cells[p].iter().enumerate() {
            for (x, s) in row.iter().enumerate() {
                let n = s.cells();
                let (color, words) = match which {
                    Which::Verdict => (verdict_color(s), (n > 0).then(|| format!("{}/{n}", s.tracked))),
                    Which::Rms if n == 0 => (EMPTY, None),
                    Which::Rms if s.tracked == 0 => (NONE_TRACKED, None),
                    Which::Rms => {
                        (ramp((s.worst_rms_m.max(1e-6).log10() - llo) / (lhi - llo)), Some(cm(s.worst_rms_m)))
                    }
                };
                let (x, y) = (x as u32, y as u32);
                squares.push(Rectangle::new(
                    [
                        (SegmentValue::Exact(x), SegmentValue::Exact(y)),
                        (SegmentValue::Exact(x + 1), SegmentValue::Exact(y + 1)),
                    ],
                    color.filled(),
                ));
                if let Some(words) = words {
                    let style =
                        ("sans-serif", size).into_font().color(&ink(color)).pos(Pos::new(HPos::Center, VPos::Center));
                    labels.push(Text::new(words, (SegmentValue::CenterOf(x), SegmentValue::CenterOf(y)), style));
                }
            }
        }
        chart.draw_series(squares).map_err(err)?;
        chart.draw_series(labels).map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sq(tracked: usize, off_track: usize, diverged: usize) -> Square {
        Square { tracked, off_track, diverged, incomplete: 0, worst_rms_m: 0.01 }
    }

    #[test]
    fn diverged_and_off_track_squares_differ_and_so_do_different_shares() {
        assert_eq!(verdict_color(&sq(25, 0, 0)), TRACKED);
        assert_eq!(verdict_color(&sq(0, 0, 25)), DIVERGED);
        assert_eq!(verdict_color(&sq(0, 25, 0)), OFF_TRACK);
        assert_ne!(verdict_color(&sq(8, 0, 17)), verdict_color(&sq(8, 17, 0)));
        assert_ne!(verdict_color(&sq(8, 0, 17)), verdict_color(&sq(11, 0, 14)));
        // One tracked cell of 25 already differs from none, and 24 from all.
        assert_ne!(verdict_color(&sq(1, 0, 24)), DIVERGED);
        assert_ne!(verdict_color(&sq(24, 0, 1)), TRACKED);
        assert_eq!(verdict_color(&Square::default()), EMPTY);
    }

    #[test]
    fn labels_read_on_their_squares() {
        assert_eq!(ink(TRACKED), WHITE);
        assert_eq!(ink(OFF_TRACK), BLACK);
        assert_eq!(ink(DIVERGED), WHITE);
        assert_eq!(ink(ramp(0.0)), WHITE);
        assert_eq!(ink(ramp(1.0)), BLACK);
        assert_eq!((cm(0.0052), cm(0.0216), cm(0.14)), ("0.52".into(), "2.2".into(), "14".into()));
    }
}
