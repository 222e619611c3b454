//! Progress of a long run: a bar on a terminal, a plain line every few seconds
//! otherwise (CI logs).

use std::cell::Cell;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Without a terminal, a progress line is printed this often.
const PRINT_PERIOD: Duration = Duration::from_secs(2);

pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    name: String,
    unit: &'static str,
    started: Instant,
    /// Units done when the first update came (resumed work), for the ETA.
    first: Cell<Option<u64>>,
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
            self.first.set(Some(done));
        }
        match &self.bar {
            Some(b) => {
                b.set_length(total);
                b.set_position(done);
            }
            None if self.last_print.get().elapsed() > PRINT_PERIOD => {
                let first = *self.first.get().get_or_insert(0);
                let rate = done.saturating_sub(first) as f64 / self.started.elapsed().as_secs_f64();
                let eta = match rate > 0.0 {
                    true => format!(", ETA {:.0} s", total.saturating_sub(done) as f64 / rate),
                    false => String::new(),
                };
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
