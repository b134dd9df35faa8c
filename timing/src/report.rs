//! What every benchmark hands back: tables, goals, notes and JSON, and where they are written.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde::Serialize;

/// Version of the JSON layout written by [`Section::write_json`].
pub const JSON_SCHEMA_VERSION: u32 = 1;

/// A plain table, printed as aligned text and as Markdown.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Table {
    /// Caption.
    pub title: String,
    /// Column headers.
    pub headers: Vec<String>,
    /// Rows, each as long as `headers`.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// An empty table with a caption and headers.
    pub fn new(title: impl Into<String>, headers: &[&str]) -> Self {
        Self {
            title: title.into(),
            headers: headers.iter().map(|h| (*h).to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// Appends a row (padded or cut to the header count).
    pub fn push(&mut self, mut row: Vec<String>) {
        row.resize(self.headers.len(), String::new());
        self.rows.push(row);
    }

    fn widths(&self) -> Vec<usize> {
        let mut widths: Vec<usize> = self.headers.iter().map(|h| h.chars().count()).collect();
        for row in &self.rows {
            for (w, cell) in widths.iter_mut().zip(row) {
                *w = (*w).max(cell.chars().count());
            }
        }
        widths
    }

    /// Aligned text for a terminal.
    pub fn to_text(&self) -> String {
        let widths = self.widths();
        let line = |cells: &[String]| -> String {
            cells
                .iter()
                .zip(&widths)
                .map(|(c, w)| format!("{c:<w$}"))
                .collect::<Vec<_>>()
                .join("  ")
                .trim_end()
                .to_string()
        };
        let mut out = format!("{}\n", self.title);
        out.push_str(&line(&self.headers));
        out.push('\n');
        let total: usize = widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1);
        out.push_str(&"-".repeat(total));
        out.push('\n');
        for row in &self.rows {
            out.push_str(&line(row));
            out.push('\n');
        }
        out
    }

    /// A GitHub-flavoured Markdown table with its caption in bold above.
    pub fn to_markdown(&self) -> String {
        let escape = |s: &str| s.replace('|', "\\|");
        let mut out = format!("**{}**\n\n", self.title);
        out.push_str(&format!(
            "| {} |\n",
            self.headers
                .iter()
                .map(|h| escape(h))
                .collect::<Vec<_>>()
                .join(" | ")
        ));
        out.push_str(&format!(
            "|{}\n",
            self.headers.iter().map(|_| "---|").collect::<String>()
        ));
        for row in &self.rows {
            out.push_str(&format!(
                "| {} |\n",
                row.iter()
                    .map(|c| escape(c))
                    .collect::<Vec<_>>()
                    .join(" | ")
            ));
        }
        out
    }
}

/// One of the project's stated performance goals, and how this run did against it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Goal {
    /// What is measured, e.g. "iceoryx2 one-way p50".
    pub name: String,
    /// The target, e.g. "<= 2 us".
    pub target: String,
    /// What this run measured, formatted.
    pub measured: String,
    /// Whether the target was met; `None` when it could not be measured.
    pub met: Option<bool>,
}

impl Goal {
    /// A goal with a verdict.
    pub fn new(name: &str, target: &str, measured: String, met: Option<bool>) -> Self {
        Self {
            name: name.to_string(),
            target: target.to_string(),
            measured,
            met,
        }
    }

    /// "met", "MISSED" or "not measured".
    pub fn verdict(&self) -> &'static str {
        match self.met {
            Some(true) => "met",
            Some(false) => "MISSED",
            None => "not measured",
        }
    }
}

/// The machine a run measured, and how busy it was.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MachineInfo {
    /// Logical CPUs available to this process.
    pub cpus: usize,
    /// CPU model from /proc/cpuinfo.
    pub cpu_model: String,
    /// Kernel release.
    pub kernel: String,
    /// 1-minute load average when the benchmark started.
    pub load_average_1min_start: Option<f64>,
    /// 1-minute load average when it ended.
    pub load_average_1min_end: Option<f64>,
}

fn load_average_1min() -> Option<f64> {
    fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

impl MachineInfo {
    /// Reads the machine's description now (the end load average is filled by
    /// [`MachineInfo::finish`]).
    pub fn probe() -> Self {
        let cpu_model = fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|text| {
                text.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".to_string());
        let kernel = fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".to_string());
        Self {
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel,
            load_average_1min_start: load_average_1min(),
            load_average_1min_end: None,
        }
    }

    /// Records the load average at the end of the benchmark.
    pub fn finish(&mut self) {
        self.load_average_1min_end = load_average_1min();
    }

    /// A note when the machine was busy (load above half its CPUs): figures are noisy.
    pub fn noise_note(&self) -> Option<String> {
        let worst = self
            .load_average_1min_start
            .into_iter()
            .chain(self.load_average_1min_end)
            .fold(0.0f64, f64::max);
        (worst > 0.5 * self.cpus as f64).then(|| {
            format!(
                "the machine was busy during this run (1-min load average up to {worst:.2} on \
                 {} CPUs): tails are inflated by other processes",
                self.cpus
            )
        })
    }
}

/// Everything one benchmark produced.
#[derive(Clone, Debug, Serialize)]
pub struct Section {
    /// JSON layout version ([`JSON_SCHEMA_VERSION`]).
    pub schema_version: u32,
    /// Subcommand name: "ipc", "jitter", "core", ...
    pub benchmark: String,
    /// The machine and its load.
    pub machine: MachineInfo,
    /// The settings the benchmark ran with.
    pub config: serde_json::Value,
    /// Tables for people.
    pub tables: Vec<Table>,
    /// Goals and verdicts.
    pub goals: Vec<Goal>,
    /// Caveats: what could not be measured, refused privileges, noise.
    pub notes: Vec<String>,
    /// Machine-readable results (layout per benchmark, documented in the README).
    pub results: serde_json::Value,
    /// Plots written next to the JSON, file names relative to the output folder.
    pub plots: Vec<String>,
}

impl Section {
    /// An empty section for `benchmark`, probing the machine now.
    pub fn new(benchmark: &str, config: serde_json::Value) -> Self {
        Self {
            schema_version: JSON_SCHEMA_VERSION,
            benchmark: benchmark.to_string(),
            machine: MachineInfo::probe(),
            config,
            tables: Vec::new(),
            goals: Vec::new(),
            notes: Vec::new(),
            results: serde_json::Value::Null,
            plots: Vec::new(),
        }
    }

    /// Closes the section: records the end load and adds a noise note when busy.
    pub fn finish(&mut self) {
        self.machine.finish();
        if let Some(note) = self.machine.noise_note() {
            self.notes.push(note);
        }
    }

    /// Text for the terminal: tables, goals, notes.
    pub fn to_text(&self) -> String {
        let mut out = format!("== {} ==\n", self.benchmark);
        for t in &self.tables {
            out.push_str(&t.to_text());
            out.push('\n');
        }
        if !self.goals.is_empty() {
            out.push_str(&self.goals_table().to_text());
            out.push('\n');
        }
        for n in &self.notes {
            out.push_str(&format!("note: {n}\n"));
        }
        out
    }

    /// The goals as a table.
    pub fn goals_table(&self) -> Table {
        let mut t = Table::new(
            format!("{}: goals", self.benchmark),
            &["goal", "target", "measured", "verdict"],
        );
        for g in &self.goals {
            t.push(vec![
                g.name.clone(),
                g.target.clone(),
                g.measured.clone(),
                g.verdict().to_string(),
            ]);
        }
        t
    }

    /// Markdown for report.md.
    pub fn to_markdown(&self) -> String {
        let mut out = format!("## {}\n\n", self.benchmark);
        for t in &self.tables {
            out.push_str(&t.to_markdown());
            out.push('\n');
        }
        if !self.goals.is_empty() {
            out.push_str(&self.goals_table().to_markdown());
            out.push('\n');
        }
        for n in &self.notes {
            out.push_str(&format!("- {n}\n"));
        }
        if !self.notes.is_empty() {
            out.push('\n');
        }
        for p in &self.plots {
            out.push_str(&format!("![{p}]({p})\n\n"));
        }
        out
    }

    /// Writes `<dir>/<benchmark>.json` and returns its path.
    pub fn write_json(&self, dir: &Path) -> io::Result<PathBuf> {
        fs::create_dir_all(dir)?;
        let path = dir.join(format!("{}.json", self.benchmark));
        let text = serde_json::to_string_pretty(self).map_err(io::Error::other)?;
        fs::write(&path, text + "\n")?;
        Ok(path)
    }
}

/// Formats a ratio as `12.3x`.
pub fn format_ratio(r: f64) -> String {
    if r.is_finite() {
        format!("{r:.1}x")
    } else {
        "n/a".to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_renders_aligned_text_and_markdown() {
        let mut t = Table::new("demo", &["name", "p50"]);
        t.push(vec!["iceoryx2".into(), "0.8 us".into()]);
        t.push(vec!["a|b".into()]);
        let text = t.to_text();
        assert!(text.contains("iceoryx2  0.8 us"), "{text}");
        let md = t.to_markdown();
        assert!(md.contains("| name | p50 |\n|---|---|\n"), "{md}");
        assert!(md.contains("| a\\|b |  |"), "{md}");
    }

    #[test]
    fn goal_verdicts() {
        assert_eq!(Goal::new("g", "t", "m".into(), Some(true)).verdict(), "met");
        assert_eq!(
            Goal::new("g", "t", "m".into(), Some(false)).verdict(),
            "MISSED"
        );
        assert_eq!(
            Goal::new("g", "t", "m".into(), None).verdict(),
            "not measured"
        );
    }

    #[test]
    fn noise_note_only_when_busy() {
        let mut m = MachineInfo::probe();
        m.cpus = 2;
        m.load_average_1min_start = Some(0.1);
        m.load_average_1min_end = Some(0.2);
        assert!(m.noise_note().is_none());
        m.load_average_1min_end = Some(1.9);
        assert!(m.noise_note().unwrap().contains("1.90"));
    }
}
