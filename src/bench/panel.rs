//! `glint bench panel`: the shipped 16-tile panel (8 distinct 20×20 designs) against one of
//! its 20×20 tiles alone, both built cold in this run, each in a child `glint build` with
//! fresh output and cache folders (issue 14: the panel in ≤ 9× one tile's wall time, with
//! CPU time ÷ wall time ≥ 1.7 on 2 cores).

use std::path::Path;
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::{scale::cold_child_build, workspace, Res};

/// What one cold build measured, and the panel figures its summary reported.
struct Measured {
    wall_s: f64,
    cpu_s: f64,
    /// The child's threads in state R (running or waiting for a core), on average.
    runnable: f64,
    tiles: usize,
    /// Distinct designs among the placed tiles (0 for a project without `[panel]`).
    distinct: usize,
}

pub(super) fn bench_panel() -> Res<()> {
    let (dir, panel) = workspace("panel")?;
    let tile = panel.with_file_name("panel-one-tile.toml");
    std::fs::write(&tile, one_tile(&std::fs::read_to_string(&panel)?)?)?;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let one = cold_build(&tile, dir.path())?;
    let all = cold_build(&panel, dir.path())?;
    println!(
        "\n[panel] load average before: {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "[panel] one 20×20 tile: cold {:.2} s (CPU {:.2} s, CPU/wall {:.2})",
        one.wall_s,
        one.cpu_s,
        one.cpu_s / one.wall_s
    );
    println!(
        "[panel] panel of {} tiles, {} distinct designs: cold {:.2} s (CPU {:.2} s)",
        all.tiles, all.distinct, all.wall_s, all.cpu_s
    );
    println!(
        "[panel] panel/tile wall-time ratio {:.2}× (goal ≤ 9); panel CPU/wall {:.2} (goal ≥ 1.7 on 2 cores)",
        all.wall_s / one.wall_s,
        all.cpu_s / all.wall_s
    );
    // On a shared machine CPU/wall also counts the time other processes held the cores;
    // the threads that wanted a core show what the build would use with the cores free.
    println!(
        "[panel] panel threads runnable on average {:.2} (tile alone {:.2}): CPU/wall with the cores free",
        all.runnable, one.runnable
    );
    Ok(())
}

/// The panel project reduced to its first tile, without `[panel]`: the same design
/// settings, one 20×20 tile.
fn one_tile(text: &str) -> Res<String> {
    let mut doc: toml_edit::DocumentMut = text.parse()?;
    doc.remove("panel");
    let tiles = doc["tile"]
        .as_array_of_tables_mut()
        .ok_or("projects/panel.toml has no [[tile]]")?;
    if tiles.is_empty() {
        return Err("projects/panel.toml has no [[tile]]".into());
    }
    while tiles.len() > 1 {
        tiles.remove(tiles.len() - 1);
    }
    Ok(doc.to_string())
}

/// Build `project` cold in a child `glint build --message-format json`: wall and CPU time
/// (user + system, from `wait4`, so only this child's), and the panel's counts from the
/// `build-finished` event.
fn cold_build(project: &Path, root: &Path) -> Res<Measured> {
    let stem = project.file_stem().and_then(|s| s.to_str()).unwrap_or("p");
    let events = root.join(format!("events-{stem}.jsonl"));
    let (run, runnable) = cold_child_build(
        project,
        root,
        &["--message-format", "json"],
        (std::fs::File::create(&events)?.into(), Stdio::null()),
        runnable_threads,
    )?;
    let text = std::fs::read_to_string(&events)?;
    let finished: serde_json::Value = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|e| e["reason"] == "build-finished")
        .ok_or("the build printed no build-finished event")?;
    let count = |v: &serde_json::Value| v.as_u64().unwrap_or(0) as usize;
    Ok(Measured {
        wall_s: run.wall_s,
        cpu_s: run.cpu_s,
        runnable,
        tiles: match finished["panel"].is_object() {
            true => count(&finished["panel"]["tiles"]),
            false => finished["tiles"].as_array().map_or(0, Vec::len),
        },
        distinct: count(&finished["panel"]["distinct"]),
    })
}

/// Sample the threads of process `pid` every 10 ms until `stop`: the mean number in state
/// R (running, or runnable and waiting for a core), from `/proc/<pid>/task/*/stat`.
fn runnable_threads(pid: u32, stop: &AtomicBool) -> f64 {
    let (mut sum, mut samples) = (0usize, 0usize);
    while !stop.load(Ordering::Relaxed) {
        if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
            sum += tasks
                .flatten()
                .filter(|t| {
                    std::fs::read_to_string(t.path().join("stat"))
                        .is_ok_and(|stat| task_state(&stat) == Some('R'))
                })
                .count();
            samples += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    sum as f64 / samples.max(1) as f64
}

/// The state letter of a `/proc/…/stat` line: the first field after the `(comm)`, which
/// may itself hold spaces and parentheses.
fn task_state(stat: &str) -> Option<char> {
    let after = &stat[stat.rfind(')')? + 1..];
    after.trim_start().chars().next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_is_read_after_the_last_parenthesis() {
        assert_eq!(task_state("42 (glint) R 1 42"), Some('R'));
        assert_eq!(task_state("43 (rayon (x) 1) S 1 42"), Some('S'));
        assert_eq!(task_state("44 no-comm"), None);
    }

    #[test]
    fn one_tile_keeps_the_first_tile_and_drops_the_panel() {
        let text = "[project]\nname = \"p\"\n[panel]\ngap = 3.0\n\n[[tile]]\nname = \"a\"\n\n[[tile]]\nname = \"b\"\n";
        let doc: toml_edit::DocumentMut = one_tile(text).unwrap().parse().unwrap();
        assert!(doc.get("panel").is_none());
        let tiles = doc["tile"].as_array_of_tables().unwrap();
        assert_eq!(tiles.len(), 1);
        assert_eq!(tiles.get(0).unwrap()["name"].as_str(), Some("a"));
    }
}
