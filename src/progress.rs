//! Terminal progress for `build` and `watch`: one bar per long stage (the same bars in
//! both), built-stage and explain lines, failures; all on stderr, so stdout stays free for
//! `--message-format json`.

use std::collections::BTreeMap;
use std::sync::Mutex;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::engine::{Event, Sink, Source, Status};

/// Progress bars for long stages, explain lines, failures; on stderr.
pub struct HumanSink {
    multi: MultiProgress,
    bars: Mutex<BTreeMap<(String, String), ProgressBar>>,
    explain: bool,
    /// Print a line per rebuilt stage (`build`); `watch` prints its own line per build.
    built_lines: bool,
}

impl HumanSink {
    pub fn new(explain: bool, built_lines: bool) -> Self {
        HumanSink {
            multi: MultiProgress::new(),
            bars: Mutex::new(Default::default()),
            explain,
            built_lines,
        }
    }
}

impl HumanSink {
    /// A line above the progress bars; straight to stderr when there are no bars (not a
    /// terminal), where `MultiProgress::println` would print nothing.
    fn say(&self, line: String) {
        if self.multi.is_hidden() {
            eprintln!("{line}");
        } else {
            let _ = self.multi.println(line);
        }
    }
}

impl Sink for HumanSink {
    fn event(&self, e: &Event) {
        match e {
            Event::StageStarted { tile, stage } => {
                let bar = self.multi.add(ProgressBar::new(1000));
                bar.set_style(
                    ProgressStyle::with_template(
                        "{prefix:>12} {msg:<14} [{bar:30}] {percent:>3}% {elapsed}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
                );
                bar.set_prefix(tile.clone());
                bar.set_message(stage.clone());
                self.bars
                    .lock()
                    .expect("bars")
                    .insert((tile.clone(), stage.clone()), bar);
            }
            Event::Stage {
                tile,
                stage,
                status,
                source,
                ms,
                explain,
                ..
            } => {
                if let Some(bar) = self
                    .bars
                    .lock()
                    .expect("bars")
                    .remove(&(tile.clone(), stage.clone()))
                {
                    bar.finish_and_clear();
                }
                if *source == Source::Remote {
                    self.say(format!(
                        "{:>12} {tile}/{stage} (fresh from the remote cache, {:.0} ms)",
                        "remote", ms
                    ));
                }
                if *status == Status::Built && self.built_lines {
                    let line = format!("{:>12} {tile}/{stage} ({:.0} ms)", "built", ms);
                    self.say(line);
                    if self.explain {
                        for why in explain {
                            self.say(format!("{:>12}   because {why}", ""));
                        }
                    }
                }
            }
            Event::CacheCorrupt {
                tile,
                stage,
                object,
            } => {
                self.say(format!(
                    "{:>12} {tile}/{stage}: cache object {}… failed its hash check; rebuilding",
                    "warning",
                    &object[..12]
                ));
            }
            Event::RemoteCorrupt {
                tile,
                stage,
                object,
            } => {
                self.say(format!(
                    "{:>12} {tile}/{stage}: remote cache object {}… failed its hash check; \
                     building it here",
                    "warning",
                    &object[..12]
                ));
            }
            Event::RemoteUnavailable { message } => {
                self.say(format!("{:>12} {message}", "warning"));
            }
            Event::StageFailed {
                tile,
                stage,
                message,
            } => {
                self.say(format!(
                    "{:>12} tile `{tile}`, stage `{stage}`: {message}",
                    "error"
                ));
            }
        }
    }

    fn progress(&self, tile: &str, stage: &str, f: f64) {
        if let Some(bar) = self
            .bars
            .lock()
            .expect("bars")
            .get(&(tile.to_string(), stage.to_string()))
        {
            bar.set_position((f.clamp(0.0, 1.0) * 1000.0) as u64);
        }
    }
}
