//! `rig report`: the paper's figures from recorded runs (DIR/trace.csv and
//! DIR/summary.json), as PNG and SVG, conventional beside fuzzy when both are given:
//!
//! * Fig. 2 — tracking errors x_e, y_e, θ_e over time;
//! * Fig. 3 — reference and actual path of P in the plane;
//! * Fig. 4 — wheel angular speed commands ω1, ω2;
//! * Fig. 5 — parameter estimates β̂1, β̂2 against their true values;
//! * the loop delay the plant side measured, as a histogram (`loop_delay`);
//!
//! and a markdown summary table. Text is drawn with an embedded DejaVu Sans, so it
//! renders on machines without system fonts.

use crate::run::summary::Summary;
use crate::run::trace::TraceTable;
use anyhow::{anyhow, bail, Context};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// One recorded run, as the figures need it.
pub struct Run {
    pub label: String,
    pub dir: PathBuf,
    pub trace: TraceTable,
    pub summary: Summary,
}

/// A run's name in the figures: its controller, and the plant program's file when
/// plant-sim was not the plant (`fuzzy, plant mujoco_plant.py`).
fn label(controller: &str, plant_cmd: Option<&str>) -> String {
    let Some(line) = plant_cmd else { return controller.to_owned() };
    let words: Vec<&str> = line.split_whitespace().collect();
    let program = words.iter().rev().find(|w| !w.starts_with('-') && (w.contains('/') || w.contains('.')));
    let program = program.or(words.first()).copied().unwrap_or("program");
    let name = Path::new(program).file_name().map_or(program.into(), |n| n.to_string_lossy());
    format!("{controller}, plant {name}")
}

impl Run {
    pub fn load(dir: &Path) -> anyhow::Result<Run> {
        let trace_path = dir.join("trace.csv");
        let text = std::fs::read_to_string(&trace_path).with_context(|| format!("reading {}", trace_path.display()))?;
        let trace = TraceTable::parse(&text).with_context(|| format!("reading {}", trace_path.display()))?;
        if trace.is_empty() {
            bail!("{} holds no step", trace_path.display());
        }
        let summary_path = dir.join("summary.json");
        let text =
            std::fs::read_to_string(&summary_path).with_context(|| format!("reading {}", summary_path.display()))?;
        let summary: Summary =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", summary_path.display()))?;
        Ok(Run { label: label(&summary.controller, summary.plant_cmd.as_deref()), dir: dir.to_owned(), trace, summary })
    }

    pub fn col(&self, name: &str) -> anyhow::Result<&[f64]> {
        self.trace.col(name).ok_or_else(|| anyhow!("{}: no column {name}", self.dir.display()))
    }
}

fn range(series: &[&[f64]]) -> (f64, f64) {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

type Series<'a> = (&'a str, &'a [f64], &'a [f64], RGBColor, bool);

/// One panel: named (x, y) series, solid or dashed.
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    equal_axes: bool,
    legend: SeriesLabelPosition,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let xs: Vec<&[f64]> = series.iter().map(|s| s.1).collect();
    let ys: Vec<&[f64]> = series.iter().map(|s| s.2).collect();
    let (mut x0, mut x1) = range(&xs);
    let (mut y0, mut y1) = range(&ys);
    if equal_axes {
        let (cx, cy, half) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0, (x1 - x0).max(y1 - y0) / 2.0);
        (x0, x1, y0, y1) = (cx - half, cx + half, cy - half, cy + half);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(62)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for &(name, x, y, color, dashed) in series {
        let points = x.iter().copied().zip(y.iter().copied());
        let style = ShapeStyle { color: color.to_rgba(), filled: false, stroke_width: 2 };
        let drawn = if dashed {
            chart.draw_series(DashedLineSeries::new(points, 8, 5, style))
        } else {
            chart.draw_series(LineSeries::new(points, style))
        };
        drawn
            .map_err(|e| anyhow!("{e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .position(legend)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

const BLUE_: RGBColor = RGBColor(31, 119, 180);
const ORANGE_: RGBColor = RGBColor(255, 127, 14);
const GREEN_: RGBColor = RGBColor(44, 160, 44);
const GREY_: RGBColor = RGBColor(90, 90, 90);

/// The four figures of the paper, each drawn on `root` with one panel per run.
fn figure<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, which: u8, runs: &[Run]) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((1, runs.len()));
    for (area, run) in panels.iter().zip(runs) {
        figure_panel(area, which, run)?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// A curve over time: legend, trace column, colour.
type TimeCurve = (&'static str, &'static str, RGBColor);

/// Fig. 2 and Fig. 4: (title, y label, curves).
const TIME_FIGURES: [(&str, &str, &[TimeCurve]); 2] = [
    (
        "Fig. 2 — tracking errors",
        "error [m], [rad]",
        &[("x_e [m]", "x_e", BLUE_), ("y_e [m]", "y_e", ORANGE_), ("θ_e [rad]", "theta_e", GREEN_)],
    ),
    (
        "Fig. 4 — wheel angular speeds",
        "ω [rad/s]",
        &[("ω1 (right)", "omega_1", BLUE_), ("ω2 (left)", "omega_2", ORANGE_)],
    ),
];

/// Fig. `which` of one run.
fn figure_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, which: u8, run: &Run) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let l = &run.label;
    match which {
        2 | 4 => {
            let (title, y_label, curves) = TIME_FIGURES[usize::from(which == 4)];
            let t = run.col("t")?;
            let series = curves
                .iter()
                .map(|&(name, col, color)| Ok((name, t, run.col(col)?, color, false)))
                .collect::<anyhow::Result<Vec<Series>>>()?;
            let title = format!("{title} ({l})");
            panel(area, &title, "t [s]", y_label, &series, false, SeriesLabelPosition::UpperRight)
        }
        6 => delay_panel(area, run),
        3 => {
            let series = [
                ("reference", run.col("x_r")?, run.col("y_r")?, GREY_, true),
                ("actual", run.col("x")?, run.col("y")?, BLUE_, false),
            ];
            let title = format!("Fig. 3 — path of P ({l})");
            panel(area, &title, "x [m]", "y [m]", &series, true, SeriesLabelPosition::UpperRight)
        }
        _ => estimates_panel(area, run),
    }
}

/// The loop delay histogram of one run (its log-spaced bins, on a linear axis in ms).
fn delay_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, run: &Run) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let title = format!("loop delay ({})", run.label);
    let Some(d) = run.summary.loop_delay.as_ref().filter(|d| !d.histogram.is_empty()) else {
        let style = ("sans-serif", 20).into_font();
        area.titled(&title, ("sans-serif", 22)).map_err(|e| anyhow!("{e}"))?;
        return area
            .draw_text("the plant side reported no loop delay", &style.into(), (40, 80))
            .map_err(|e| anyhow!("{e}"));
    };
    let bars: Vec<(f64, f64, u64)> =
        d.histogram.iter().map(|b| (b.lo_us / 1e3, b.hi_or_one_bin_us() / 1e3, b.count)).collect();
    let x1 = bars.iter().map(|b| b.1).fold(0.0, f64::max) * 1.1;
    let y1 = bars.iter().map(|b| b.2).max().unwrap_or(1) as f64 * 1.1;
    let caption = format!("{title}: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs", d.p50_us, d.p99_us, d.max_us);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(62)
        .build_cartesian_2d(0.0..x1.max(1e-3), 0.0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(format!("delay [ms], measured by {} ({} clock)", d.measured_by, d.clock))
        .y_desc("commands")
        .y_label_formatter(&|c| format!("{c:.0}"))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(bars.iter().map(|&(lo, hi, c)| Rectangle::new([(lo, 0.0), (hi, c as f64)], BLUE_.filled())))
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Fig. 5: the parameter estimates of one run against their true values.
fn estimates_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, run: &Run) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let t = run.col("t")?;
    let truth = run.summary.beta_true;
    let (b1, b2) = (vec![truth[0]; t.len()], vec![truth[1]; t.len()]);
    panel(
        area,
        &format!("Fig. 5 — parameter estimates ({})", run.label),
        "t [s]",
        "β [1/m], [-]",
        &[
            ("estimate of β1", t, run.col("beta1_hat")?, BLUE_, false),
            ("estimate of β2", t, run.col("beta2_hat")?, ORANGE_, false),
            ("true β1 = 1/r", t, &b1, BLUE_, true),
            ("true β2 = R/r", t, &b2, ORANGE_, true),
        ],
        false,
        SeriesLabelPosition::LowerRight,
    )
}

fn fmt_opt(v: Option<f64>, unit: &str, digits: usize) -> String {
    v.map_or_else(|| "never".to_owned(), |x| format!("{x:.digits$} {unit}"))
}

/// The markdown summary table.
pub fn table(runs: &[Run]) -> String {
    let mut out = String::from("| | ");
    out += &runs.iter().map(|r| r.label.as_str()).collect::<Vec<_>>().join(" | ");
    out += " |\n|---|";
    out += &"---|".repeat(runs.len());
    out.push('\n');
    type Cell<'a> = &'a dyn Fn(&Summary) -> String;
    let rows: [(&str, Cell); 8] = [
        ("verdict", &|s| s.verdict.outcome.name().to_owned()),
        ("position error at 0.2 s", &|s| fmt_opt(Some(s.position_error_at_0_2_s_m), "m", 4)),
        ("settling time (2 cm)", &|s| fmt_opt(s.settle_time_2cm_s, "s", 3)),
        ("RMS position error", &|s| fmt_opt(Some(s.rms_position_error_m), "m", 4)),
        ("final x_e", &|s| fmt_opt(Some(s.final_error.x_e_m), "m", 4)),
        ("final y_e", &|s| fmt_opt(Some(s.final_error.y_e_m), "m", 4)),
        ("final θ_e", &|s| fmt_opt(Some(s.final_error.theta_e_rad), "rad", 4)),
        ("loop delay p50/p99/max", &|s| match &s.loop_delay {
            Some(d) => format!("{:.0}/{:.0}/{:.0} µs", d.p50_us, d.p99_us, d.max_us),
            None => "n/a".to_owned(),
        }),
    ];
    for (name, f) in rows {
        out += &format!("| {name} | {} |\n", runs.iter().map(|r| f(&r.summary)).collect::<Vec<_>>().join(" | "));
    }
    out
}

/// Makes the embedded font plotters' "sans-serif".
pub(crate) fn register_font() -> anyhow::Result<()> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow!("the embedded font does not load"))
}

/// Draws the figures of `dirs` into `out`; returns the files written.
pub fn report(dirs: &[PathBuf], out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dirs.is_empty() {
        bail!("no run directory given");
    }
    register_font()?;
    let runs = dirs.iter().map(|d| Run::load(d)).collect::<anyhow::Result<Vec<_>>>()?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let size = (720 * runs.len() as u32, 520);
    let mut written = Vec::new();
    for (which, name) in
        [(2u8, "fig2_errors"), (3, "fig3_path"), (4, "fig4_wheel_speeds"), (5, "fig5_estimates"), (6, "loop_delay")]
    {
        let png = out.join(format!("{name}.png"));
        figure(BitMapBackend::new(&png, size).into_drawing_area(), which, &runs)
            .with_context(|| format!("drawing {}", png.display()))?;
        let svg = out.join(format!("{name}.svg"));
        figure(SVGBackend::new(&svg, size).into_drawing_area(), which, &runs)
            .with_context(|| format!("drawing {}", svg.display()))?;
        written.extend([png, svg]);
    }
    let md = out.join("summary.md");
    std::fs::write(&md, table(&runs)).with_context(|| format!("writing {}", md.display()))?;
    written.push(md);
    Ok(written)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_runs_label_names_its_plant_program_by_its_file() {
        assert_eq!(super::label("fuzzy", None), "fuzzy");
        let line = "/venv/bin/python3 python/examples/mujoco_plant.py --flag";
        assert_eq!(super::label("fuzzy", Some(line)), "fuzzy, plant mujoco_plant.py");
        assert_eq!(super::label("kanayama", Some("my-plant")), "kanayama, plant my-plant");
    }
}
