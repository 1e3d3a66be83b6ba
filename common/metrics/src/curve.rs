//! The learning curve on disk, for `pickfleet plot`: `curve.csv` (one row per update: env
//! steps, updates, the periodic evaluation where there was one, the training return and the
//! losses) and, in a fleet, the evaluator's `eval.csv` (one row per evaluated weights version
//! and cell). `pickfleet train` writes `curve.csv`, its own evaluations in it, to its `--out`
//! folder; in a fleet (`pickfleet launch`) the learner appends `curve.csv` and the evaluator
//! writes `eval.csv`, both in `checkpoint.dir` (the folder the fleet owns), each the process
//! that owns the numbers, and [`with_evaluations`] joins them by weights version (the
//! learner's version is its update count). Both survive `--resume`: rows after the checkpoint
//! a run resumes from belong to a history it trains again, and are dropped.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The learner's curve in a checkpoint folder.
pub const CURVE_FILE: &str = "curve.csv";
/// The first evaluator's results in a checkpoint folder (what `pickfleet plot` joins).
pub const EVAL_FILE: &str = "eval.csv";

/// The file of evaluator `id`: [`EVAL_FILE`] for evaluator 0, `eval-<id>.csv` for the others
/// (each writes its own; two writing one file would lose rows).
pub fn eval_file(id: u32) -> String {
    match id {
        0 => EVAL_FILE.to_string(),
        id => format!("eval-{id}.csv"),
    }
}

const CURVE_HEADER: &str = "env_steps,updates,eval_success_rate,eval_completion,eval_avg_picked,train_return,policy_loss,value_loss,entropy";
const EVAL_HEADER: &str = "version,split,objects,episodes,completion,avg_picked,success_rate_all";

/// A curve file that could not be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {why}", path.display())]
pub struct CurveError {
    pub path: PathBuf,
    pub why: String,
}

fn error(path: &Path, why: impl ToString) -> CurveError {
    CurveError { path: path.to_path_buf(), why: why.to_string() }
}

/// One point of the curve; `None` where the value was not measured at this point.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub updates: u64,
    pub eval_success_rate: Option<f64>,
    pub eval_completion: Option<f64>,
    pub eval_avg_picked: Option<f64>,
    pub train_return: Option<f64>,
    pub policy_loss: Option<f64>,
    pub value_loss: Option<f64>,
    pub entropy: Option<f64>,
}

fn cell(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.6}")).unwrap_or_default()
}

impl CurvePoint {
    fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{}\n",
            self.env_steps,
            self.updates,
            cell(self.eval_success_rate),
            cell(self.eval_completion),
            cell(self.eval_avg_picked),
            cell(self.train_return),
            cell(self.policy_loss),
            cell(self.value_loss),
            cell(self.entropy)
        )
    }
}

/// Writes `points` as a whole `curve.csv` (header and every row), atomically.
pub fn write_csv(points: &[CurvePoint], path: &Path) -> Result<(), CurveError> {
    let mut text = format!("{CURVE_HEADER}\n");
    points.iter().for_each(|p| text.push_str(&p.csv_row()));
    write_atomically(path, &text)
}

/// Creates the folder `path` goes in, if it has one.
fn create_parent(path: &Path) -> Result<(), CurveError> {
    match path.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => std::fs::create_dir_all(dir).map_err(|e| error(dir, e)),
        None => Ok(()),
    }
}

fn write_atomically(path: &Path, text: &str) -> Result<(), CurveError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, text).map_err(|e| error(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| error(path, e))
}

/// The rows of the CSV file at `path` after its header, which must be `header`, each of `width`
/// cells, with its line number; `what` names the file kind.
fn read_rows(
    path: &Path,
    header: &str,
    what: &str,
    width: usize,
) -> Result<Vec<(usize, Vec<String>)>, CurveError> {
    let text = std::fs::read_to_string(path).map_err(|e| error(path, e))?;
    let mut lines = text.lines();
    if lines.next().unwrap_or_default() != header {
        return Err(error(path, format!("not a pickfleet {what} (its header differs)")));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let cells: Vec<String> = line.split(',').map(str::to_string).collect();
            if cells.len() != width {
                let why = format!("line {} has {} cells, not {width}", i + 2, cells.len());
                return Err(error(path, why));
            }
            Ok((i + 2, cells))
        })
        .collect()
}

fn integer(path: &Path, row: usize, c: &str) -> Result<u64, CurveError> {
    c.parse::<u64>().map_err(|e| error(path, format!("line {row}: `{c}`: {e}")))
}

fn number(path: &Path, row: usize, c: &str) -> Result<Option<f64>, CurveError> {
    if c.is_empty() {
        return Ok(None);
    }
    c.parse::<f64>().map(Some).map_err(|e| error(path, format!("line {row}: `{c}`: {e}")))
}

/// Reads a `curve.csv` that [`write_csv`] or a [`CurveLog`] wrote (empty cells: not measured).
pub fn read_csv(path: &Path) -> Result<Vec<CurvePoint>, CurveError> {
    let mut points = Vec::new();
    for (row, cells) in read_rows(path, CURVE_HEADER, CURVE_FILE, 9)? {
        let num = |i: usize| number(path, row, &cells[i]);
        points.push(CurvePoint {
            env_steps: integer(path, row, &cells[0])?,
            updates: integer(path, row, &cells[1])?,
            eval_success_rate: num(2)?,
            eval_completion: num(3)?,
            eval_avg_picked: num(4)?,
            train_return: num(5)?,
            policy_loss: num(6)?,
            value_loss: num(7)?,
            entropy: num(8)?,
        });
    }
    Ok(points)
}

/// The points of the curve at `path` up to update `updates` (where a resumed run continues);
/// later points belong to updates the checkpoint does not hold and are trained again. A
/// missing file gives none; an unreadable one too, with a warning (the curve starts again).
pub fn resumed_curve(path: &Path, updates: u64) -> Vec<CurvePoint> {
    if !path.exists() {
        return Vec::new();
    }
    match read_csv(path) {
        Ok(mut points) => {
            points.retain(|p| p.updates <= updates);
            points
        }
        Err(e) => {
            tracing::warn!("{e}; the learning curve starts again at update {updates}");
            Vec::new()
        }
    }
}

/// The learner's `curve.csv`, appended one row per update. Opening it keeps the rows of the
/// history a resumed run continues (see [`resumed_curve`]) and rewrites the file with them.
/// A run's curve starts with the point of its first weights (no losses yet), so that the
/// evaluation of those weights has a place on it.
#[derive(Debug)]
pub struct CurveLog {
    path: PathBuf,
    file: std::fs::File,
}

impl CurveLog {
    /// Opens `path` for a run at `env_steps` and update `updates` (0 and 0 for a fresh run,
    /// whose file starts again).
    pub fn open(path: &Path, env_steps: u64, updates: u64) -> Result<Self, CurveError> {
        create_parent(path)?;
        let mut kept = resumed_curve(path, updates);
        if kept.last().is_none_or(|p| p.updates < updates) {
            kept.push(CurvePoint { env_steps, updates, ..Default::default() });
        }
        write_csv(&kept, path)?;
        let file =
            std::fs::OpenOptions::new().append(true).open(path).map_err(|e| error(path, e))?;
        Ok(Self { path: path.to_path_buf(), file })
    }

    /// Appends one point (a whole line in one write).
    pub fn append(&mut self, point: &CurvePoint) -> Result<(), CurveError> {
        self.file.write_all(point.csv_row().as_bytes()).map_err(|e| error(&self.path, e))
    }
}

/// One cell's evaluation of one weights version, as the fleet's evaluator writes it.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRow {
    pub version: u64,
    pub split: String,
    pub objects: usize,
    pub episodes: usize,
    pub completion: f64,
    pub avg_picked: f64,
    /// Successful picks over all picks of every episode.
    pub success_rate_all: f64,
}

impl EvalRow {
    /// The cell as `eval.cells` names it, e.g. `test-20`.
    pub fn cell(&self) -> String {
        format!("{}-{}", self.split, self.objects)
    }
}

/// Writes `rows` as a whole `eval.csv`, atomically.
pub fn write_eval_csv(rows: &[EvalRow], path: &Path) -> Result<(), CurveError> {
    let mut text = format!("{EVAL_HEADER}\n");
    for r in rows {
        if r.split.contains(',') {
            return Err(error(path, format!("split `{}` holds a comma", r.split)));
        }
        text.push_str(&format!(
            "{},{},{},{},{:.6},{:.6},{:.6}\n",
            r.version,
            r.split,
            r.objects,
            r.episodes,
            r.completion,
            r.avg_picked,
            r.success_rate_all
        ));
    }
    write_atomically(path, &text)
}

/// Reads an `eval.csv` that [`write_eval_csv`] wrote.
pub fn read_eval_csv(path: &Path) -> Result<Vec<EvalRow>, CurveError> {
    let mut out = Vec::new();
    for (row, cells) in read_rows(path, EVAL_HEADER, EVAL_FILE, 7)? {
        let num = |i: usize| {
            number(path, row, &cells[i])?
                .ok_or_else(|| error(path, format!("line {row}: cell {} is empty", i + 1)))
        };
        out.push(EvalRow {
            version: integer(path, row, &cells[0])?,
            split: cells[1].clone(),
            objects: integer(path, row, &cells[2])? as usize,
            episodes: integer(path, row, &cells[3])? as usize,
            completion: num(4)?,
            avg_picked: num(5)?,
            success_rate_all: num(6)?,
        });
    }
    Ok(out)
}

/// The evaluator's `eval.csv`: the rows so far, rewritten whole after each evaluation. An
/// evaluation of version v replaces every row of version ≥ v (after a `--resume` the learner
/// trains those versions again).
#[derive(Debug)]
pub struct EvalLog {
    path: PathBuf,
    rows: Vec<EvalRow>,
}

impl EvalLog {
    /// Opens `path`, keeping the rows it holds; an unreadable file starts again, with a warning.
    pub fn open(path: &Path) -> Self {
        let rows = if path.exists() {
            read_eval_csv(path).unwrap_or_else(|e| {
                tracing::warn!("{e}; the evaluations' file starts again");
                Vec::new()
            })
        } else {
            Vec::new()
        };
        Self { path: path.to_path_buf(), rows }
    }

    /// Records one version's rows (one per cell) and rewrites the file.
    pub fn record(&mut self, evaluated: Vec<EvalRow>) -> Result<(), CurveError> {
        if let Some(version) = evaluated.iter().map(|r| r.version).min() {
            self.rows.retain(|r| r.version < version);
        }
        self.rows.extend(evaluated);
        create_parent(&self.path)?;
        write_eval_csv(&self.rows, &self.path)
    }

    pub fn rows(&self) -> &[EvalRow] {
        &self.rows
    }
}

/// `points` with the evaluations of `cell` (e.g. `test-20`) filled in at the point whose
/// update count equals the evaluated version (the learner publishes version n after update n);
/// an evaluation with no such point (the curve began later) is left out.
pub fn with_evaluations(
    mut points: Vec<CurvePoint>,
    rows: &[EvalRow],
    cell: &str,
) -> Vec<CurvePoint> {
    for row in rows.iter().filter(|r| r.cell() == cell) {
        if let Ok(i) = points.binary_search_by_key(&row.version, |p| p.updates) {
            let p = &mut points[i];
            p.eval_completion = Some(row.completion);
            p.eval_success_rate = Some(row.success_rate_all);
            p.eval_avg_picked = Some(row.avg_picked);
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(updates: u64) -> CurvePoint {
        CurvePoint {
            env_steps: 64 * updates,
            updates,
            train_return: Some(updates as f64 * 0.125 - 0.5),
            policy_loss: Some(0.015625),
            ..Default::default()
        }
    }

    fn eval(version: u64, cell: (&str, usize), completion: f64) -> EvalRow {
        EvalRow {
            version,
            split: cell.0.to_string(),
            objects: cell.1,
            episodes: 10,
            completion,
            avg_picked: 12.5,
            success_rate_all: 0.75,
        }
    }

    #[test]
    fn a_written_curve_reads_back_and_a_foreign_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join(CURVE_FILE);
        let mut points: Vec<CurvePoint> = (0..6).map(point).collect();
        points[3].eval_completion = Some(0.25);
        write_csv(&points, &csv).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        assert!(text.lines().nth(4).unwrap().starts_with("192,3,,0.250000,"), "{text}");
        assert_eq!(read_csv(&csv).unwrap(), points);
        std::fs::write(&csv, "x,y\n1,2\n").unwrap();
        let err = read_csv(&csv).unwrap_err().to_string();
        assert!(err.contains("not a pickfleet curve.csv") && err.contains("curve.csv"), "{err}");
        std::fs::write(&csv, format!("{CURVE_HEADER}\n1,2,3\n")).unwrap();
        let err = read_csv(&csv).unwrap_err().to_string();
        assert!(err.contains("line 2 has 3 cells"), "{err}");
    }

    #[test]
    fn a_resumed_log_keeps_the_history_its_checkpoint_holds_and_appends() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("run").join(CURVE_FILE);
        let mut log = CurveLog::open(&csv, 0, 0).unwrap();
        (1..=4).for_each(|u| log.append(&point(u)).unwrap());
        drop(log);
        let updates = || read_csv(&csv).unwrap().iter().map(|p| p.updates).collect::<Vec<_>>();
        assert_eq!(updates(), vec![0, 1, 2, 3, 4], "the first weights' point, then one per update");
        assert_eq!(read_csv(&csv).unwrap()[0], CurvePoint::default());
        // Resumed from the checkpoint of update 2: updates 3 and 4 are trained again.
        let mut log = CurveLog::open(&csv, 128, 2).unwrap();
        log.append(&point(3)).unwrap();
        assert_eq!(updates(), vec![0, 1, 2, 3]);
        // A fresh run over an old file starts it again; an unreadable one starts at the resumed
        // checkpoint.
        drop(CurveLog::open(&csv, 0, 0).unwrap());
        assert_eq!(updates(), vec![0]);
        std::fs::write(&csv, "not,a,curve\n").unwrap();
        drop(CurveLog::open(&csv, 128, 2).unwrap());
        let start = CurvePoint { env_steps: 128, updates: 2, ..Default::default() };
        assert_eq!(read_csv(&csv).unwrap(), vec![start]);
    }

    #[test]
    fn evaluations_replace_a_retrained_history_and_join_the_curve_by_version() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(EVAL_FILE);
        let mut log = EvalLog::open(&path);
        for v in [0, 2, 4] {
            log.record(vec![eval(v, ("test", 20), v as f64 / 10.0), eval(v, ("novel", 20), 0.1)])
                .unwrap();
        }
        // The learner resumed from version 2: the evaluator sees version 2 again.
        let mut log = EvalLog::open(&path);
        assert_eq!(log.rows().len(), 6);
        log.record(vec![eval(2, ("test", 20), 0.9)]).unwrap();
        let rows = read_eval_csv(&path).unwrap();
        assert_eq!(rows.iter().map(|r| r.version).collect::<Vec<_>>(), vec![0, 0, 2]);
        assert_eq!(rows[2].completion, 0.9);

        let curve = with_evaluations((1..=4).map(point).collect(), &rows, "test-20");
        let completions: Vec<Option<f64>> = curve.iter().map(|p| p.eval_completion).collect();
        assert_eq!(completions, vec![None, Some(0.9), None, None], "version 0 has no point");
        assert_eq!(curve[1].eval_success_rate, Some(0.75));
        assert!(with_evaluations(curve.clone(), &rows, "test-30") == curve);
        assert_eq!((eval_file(0).as_str(), eval_file(2).as_str()), (EVAL_FILE, "eval-2.csv"));

        std::fs::write(&path, format!("{EVAL_HEADER}\n1,test,20,10,,1,1\n")).unwrap();
        let err = read_eval_csv(&path).unwrap_err().to_string();
        assert!(err.contains("line 2: cell 5 is empty"), "{err}");
    }
}
