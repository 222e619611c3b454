//! Progress of a long run: a bar on a terminal, a plain line every few seconds
//! otherwise (CI logs).

use std::cell::Cell;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Without a terminal, a progress line is printed this often.
const PRINT_PERIOD: Duration = Duration::from_secs(2);

/// Seconds left for `left` units at the rate of `done` units in `elapsed_s` (none
/// before a unit was done).
fn eta_s(done: u64, elapsed_s: f64, left: u64) -> Option<f64> {
    (done > 0 && elapsed_s > 0.0).then(|| left as f64 * elapsed_s / done as f64)
}

pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    name: String,
    unit: &'static str,
    started: Instant,
    /// Units done when the first update came (resumed work), and when it came: the
    /// rate of the ETA is measured from there, not from before the work started
    /// (a run's processes take seconds to start).
    first: Cell<Option<(u64, Instant)>>,
    last_print: Cell<Instant>,
}

impl Progress {
    /// Progress in control steps.
    pub fn new(name: &str) -> Self {
        Self::with_unit(name, "steps")
    }

    /// Progress in `unit`s, with the time left.
    pub fn with_unit(name: &str, unit: &'static str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(0);
            let template = format!("{{prefix}} [{{bar:40}}] {{pos}}/{{len}} {unit} {{elapsed}}, ETA {{eta}}");
            b.set_style(
                indicatif::ProgressStyle::with_template(&template).expect("a valid template").progress_chars("=> "),
            );
            b.set_prefix(format!("rig: {name}"));
            b
        });
        let now = Instant::now();
        Self { bar, name: name.to_owned(), unit, started: now, first: Cell::new(None), last_print: Cell::new(now) }
    }

    pub fn update(&self, done: u64, total: u64) {
        if self.first.get().is_none() {
            self.first.set(Some((done, Instant::now())));
            if let Some(b) = &self.bar {
                b.reset_eta();
            }
        }
        match &self.bar {
            Some(b) => {
                b.set_length(total);
                b.set_position(done);
            }
            None if self.last_print.get().elapsed() > PRINT_PERIOD => {
                let (first, at) = self.first.get().unwrap_or((0, self.started));
                let left = eta_s(done.saturating_sub(first), at.elapsed().as_secs_f64(), total.saturating_sub(done));
                let eta = left.map_or(String::new(), |s| format!(", ETA {s:.0} s"));
                eprintln!("rig: {}: {done}/{total} {}{eta}", self.name, self.unit);
                self.last_print.set(Instant::now());
            }
            None => {}
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_eta_is_the_rate_since_the_first_update_applied_to_what_is_left() {
        // 1000 steps a second since the first update: 3500 steps left take 3.5 s.
        assert_eq!(super::eta_s(1500, 1.5, 3500), Some(3.5));
        assert_eq!(super::eta_s(0, 1.5, 3500), None);
        assert_eq!(super::eta_s(10, 0.0, 3500), None);
    }
}
