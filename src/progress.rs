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
    last_print: Cell<Instant>,
}

impl Progress {
    pub fn new(name: &str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} steps {elapsed}")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix(format!("rig: {name}"));
            b
        });
        Self { bar, name: name.to_owned(), last_print: Cell::new(Instant::now()) }
    }

    pub fn update(&self, done: u64, total: u64) {
        match &self.bar {
            Some(b) => {
                b.set_length(total);
                b.set_position(done);
            }
            None if self.last_print.get().elapsed() > PRINT_PERIOD => {
                eprintln!("rig: {}: step {done}/{total}", self.name);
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
