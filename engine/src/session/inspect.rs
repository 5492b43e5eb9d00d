//! Session summaries for `softgrasp sessions list` and `softgrasp sessions inspect`: streams and message
//! counts (from the summary's statistics, or the recovery scan), duration, metadata, the jobs' results
//! (their `job_finished` / `job_failed` events) and the model files saved beside the recording.

use super::reader::SessionReader;
use super::{to_seconds, SessionError, SESSION_FILE};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize)]
pub struct StreamSummary {
    pub stream: String,
    pub schema: String,
    pub messages: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct JobResult {
    pub time: f64,
    pub job: String,
    /// `finished` or `failed`.
    pub outcome: String,
    pub detail: serde_json::Value,
}

#[derive(Debug, Clone, Serialize)]
pub struct SessionSummary {
    pub name: String,
    pub path: PathBuf,
    pub bytes: u64,
    /// False when the file was not finished or is damaged (see `warning`).
    pub finished: bool,
    pub warning: Option<String>,
    pub start_s: f64,
    pub end_s: f64,
    pub duration_s: f64,
    pub messages: u64,
    pub chunks: usize,
    pub streams: Vec<StreamSummary>,
    pub metadata: BTreeMap<String, String>,
    /// Results of the jobs, oldest first (absent in `list`).
    pub jobs: Vec<JobResult>,
    /// Files under `models/` next to the recording.
    pub models: Vec<String>,
}

fn summary_of(reader: &SessionReader, with_jobs: bool) -> Result<SessionSummary, SessionError> {
    let path = reader.path().to_path_buf();
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let metadata = reader
        .metadata()
        .get(super::METADATA_NAME)
        .cloned()
        .unwrap_or_default();
    let name = metadata.get("session").cloned().unwrap_or_else(|| {
        dir.file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| path.display().to_string())
    });
    let (start, end) = reader.time_range_ns().unwrap_or((0, 0));
    let streams: Vec<StreamSummary> = reader
        .channels()
        .values()
        .map(|c| StreamSummary {
            stream: c.topic.clone(),
            schema: c.schema_name.clone(),
            messages: reader.counts().get(&c.id).copied().unwrap_or(0),
        })
        .collect();
    let mut jobs = Vec::new();
    if with_jobs {
        if let Some(id) = reader.channel_id("task_events") {
            for (i, c) in reader.chunks().iter().enumerate() {
                if !c.channels.contains(&id) {
                    continue;
                }
                for m in reader.read_chunk(i)? {
                    if m.channel != id {
                        continue;
                    }
                    let Ok(v) = m.json() else { continue };
                    let outcome = match v.get("event").and_then(|e| e.as_str()) {
                        Some("job_finished") => "finished",
                        Some("job_failed") => "failed",
                        _ => continue,
                    };
                    jobs.push(JobResult {
                        time: v
                            .get("time")
                            .and_then(|t| t.as_f64())
                            .unwrap_or(to_seconds(m.log_time)),
                        job: v.get("job").and_then(|j| j.as_str()).unwrap_or("?").to_string(),
                        outcome: outcome.to_string(),
                        detail: v
                            .get("detail")
                            .or_else(|| v.get("reason"))
                            .cloned()
                            .unwrap_or_default(),
                    });
                }
            }
        }
    }
    let mut models = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir.join("models")) {
        for e in rd.flatten() {
            models.push(e.file_name().to_string_lossy().to_string());
        }
    }
    models.sort();
    Ok(SessionSummary {
        name,
        bytes: reader.file_len(),
        finished: reader.finished(),
        warning: reader.warning(),
        start_s: to_seconds(start),
        end_s: to_seconds(end),
        duration_s: to_seconds(end.saturating_sub(start)),
        messages: reader.counts().values().sum(),
        chunks: reader.chunks().len(),
        streams,
        metadata,
        jobs,
        models,
        path,
    })
}

/// The summary of one recording, with its jobs' results.
pub fn inspect(path: &Path) -> Result<SessionSummary, SessionError> {
    let reader = SessionReader::open(path)?;
    summary_of(&reader, true)
}

/// Every session folder under `root` (folders holding a session.mcap), by name; a recording that
/// cannot be read is listed with its error.
#[allow(clippy::type_complexity)] // (name, summary or why it could not be read), listed once
pub fn list(root: &Path) -> Result<Vec<(String, Result<SessionSummary, SessionError>)>, SessionError> {
    let rd = std::fs::read_dir(root).map_err(|e| SessionError::io(root, e))?;
    let mut out = Vec::new();
    for e in rd.flatten() {
        let p = e.path().join(SESSION_FILE);
        if p.is_file() {
            let name = e.file_name().to_string_lossy().to_string();
            let s = SessionReader::open(&p).and_then(|r| summary_of(&r, false));
            out.push((name, s));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}
