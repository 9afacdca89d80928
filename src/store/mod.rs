//! The on-disk dataset: Parquet part files, committed atomically, safe under concurrency.
//!
//! Layout of `DIR`:
//! - `grid.yaml` — the resolved grid; a later run into `DIR` must match it exactly;
//! - `test_returns/<part>.parquet`, `train_curves/<part>.parquet`, `runs/<part>.parquet` —
//!   the three tables, flat directories, β and seed as typed columns inside the files;
//! - `manifest/<part>.json` — the commit record of a part: which runs it holds;
//! - `runs.parquet` — all `runs/` rows in one file, written when the dataset is complete;
//! - `.tmp/` — where files are written before they are renamed into place.
//!
//! A commit happens under an exclusive lock on `DIR/.lock` (an OS file lock, so it is
//! released if the process dies, even by `kill -9`): re-read the manifest, drop runs
//! somebody else already committed, write the parts to `.tmp/`, fsync, rename them into
//! place, then rename the manifest entry into place — that last rename is the commit
//! point. Parts without a manifest entry (a crash between renames) are orphans, deleted
//! under the lock by the next process. So concurrent shards, overlapping requeued SLURM
//! tasks and resumed runs never lose or duplicate a run, and no reader sees a half file.

pub mod schema;

use crate::grid::Grid;
use crate::record::RunRecord;
use anyhow::{bail, Context, Result};
use arrow_array::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The three tables, by directory name.
pub const TABLES: [&str; 3] = ["test_returns", "train_curves", "runs"];

/// A part's commit record.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ManifestEntry {
    pub part: String,
    pub run_ids: Vec<u64>,
    /// Which `--shard` wrote it ("all" without sharding).
    pub shard: String,
    pub rsem_version: String,
}

/// An open dataset directory.
pub struct Dataset {
    dir: PathBuf,
    grid: Grid,
    grid_json: String,
}

/// Held while committing; released on drop (or by the OS if the process dies).
struct Lock(File);

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = self.0.unlock();
    }
}

fn fsync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("cannot fsync directory {}", dir.display()))
}

/// Write `bytes` to `path` atomically via `tmp_dir`.
fn write_atomic(tmp_dir: &Path, path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path.file_name().expect("file name").to_string_lossy();
    let tmp = tmp_dir.join(format!("{name}.{}", std::process::id()));
    let mut f = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("cannot write {} (disk full?)", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("cannot rename into {}", path.display()))?;
    Ok(())
}

impl Dataset {
    /// Open `dir` for `grid`, creating it if needed. A `dir` holding another grid's
    /// dataset is refused; `force` deletes whatever dataset `dir` holds and starts afresh.
    pub fn open(dir: &Path, grid: &Grid, force: bool) -> Result<Dataset> {
        fs::create_dir_all(dir)
            .with_context(|| format!("cannot create output directory {}", dir.display()))?;
        let ds = Dataset {
            dir: dir.to_path_buf(),
            grid: grid.clone(),
            grid_json: grid.resolved_json(),
        };
        let _lock = ds.lock()?;
        let want = grid.resolved_yaml();
        let grid_path = dir.join("grid.yaml");
        if force {
            ds.wipe()?;
        }
        match fs::read_to_string(&grid_path) {
            Ok(have) if have == want => {}
            Ok(have) => {
                let name = serde_norway::from_str::<Grid>(&have)
                    .map(|g| g.name)
                    .unwrap_or_else(|_| "?".into());
                bail!(
                    "{} holds a dataset of a different grid (`{name}`, see {}); \
                     use another --out, or --force to delete it and start afresh",
                    dir.display(),
                    grid_path.display()
                );
            }
            Err(_) if ds.has_parts()? => bail!(
                "{} holds part files but no grid.yaml: not an rsem dataset of this grid; \
                 use another --out, or --force to delete it",
                dir.display()
            ),
            Err(_) => {}
        }
        for t in TABLES.iter().chain(&["manifest", ".tmp"]) {
            fs::create_dir_all(dir.join(t))
                .with_context(|| format!("cannot create {}", dir.join(t).display()))?;
        }
        if !grid_path.exists() {
            write_atomic(&dir.join(".tmp"), &grid_path, want.as_bytes())?;
            fsync_dir(dir)?;
        }
        ds.remove_orphans()?;
        Ok(ds)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn lock(&self) -> Result<Lock> {
        let p = self.dir.join(".lock");
        let f = fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&p)
            .with_context(|| {
                format!(
                    "cannot open lock file {} (is the directory writable?)",
                    p.display()
                )
            })?;
        f.lock()
            .with_context(|| format!("cannot lock {}", p.display()))?;
        Ok(Lock(f))
    }

    fn has_parts(&self) -> Result<bool> {
        for t in TABLES.iter().chain(&["manifest"]) {
            let d = self.dir.join(t);
            if d.is_dir() && fs::read_dir(&d)?.next().is_some() {
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn wipe(&self) -> Result<()> {
        for t in TABLES.iter().chain(&["manifest", ".tmp", "report"]) {
            let d = self.dir.join(t);
            if d.exists() {
                fs::remove_dir_all(&d).with_context(|| format!("cannot remove {}", d.display()))?;
            }
        }
        for f in ["grid.yaml", "runs.parquet"] {
            let p = self.dir.join(f);
            if p.exists() {
                fs::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
            }
        }
        Ok(())
    }

    /// Read every manifest entry. Caller holds the lock or accepts a snapshot.
    pub fn manifest(&self) -> Result<Vec<ManifestEntry>> {
        read_manifest(&self.dir)
    }

    /// Delete part files no manifest entry names, and stale temporaries. Under the lock,
    /// nobody else is between "parts renamed" and "manifest renamed", so these are crashes.
    fn remove_orphans(&self) -> Result<()> {
        let parts: std::collections::HashSet<String> =
            self.manifest()?.into_iter().map(|e| e.part).collect();
        for t in TABLES {
            for e in fs::read_dir(self.dir.join(t))? {
                let p = e?.path();
                let stem = p.file_stem().map(|s| s.to_string_lossy().to_string());
                if stem.is_some_and(|s| !parts.contains(&s)) {
                    fs::remove_file(&p)
                        .with_context(|| format!("cannot remove orphan {}", p.display()))?;
                }
            }
        }
        for e in fs::read_dir(self.dir.join(".tmp"))? {
            let _ = fs::remove_file(e?.path());
        }
        Ok(())
    }

    /// Run ids committed so far, with how many times each appears (more than once would
    /// be a bug; `rsem status` reports it).
    pub fn committed(&self) -> Result<BTreeMap<u64, u32>> {
        let mut m = BTreeMap::new();
        for e in self.manifest()? {
            for id in e.run_ids {
                *m.entry(id).or_insert(0) += 1;
            }
        }
        Ok(m)
    }

    fn props(&self, table: &str) -> WriterProperties {
        let axes = serde_json::to_string(&self.grid.axis_names()).expect("serialises");
        WriterProperties::builder()
            .set_compression(Compression::ZSTD(
                ZstdLevel::try_new(3).expect("valid level"),
            ))
            .set_key_value_metadata(Some(vec![
                KeyValue::new("rsem.version".into(), env!("CARGO_PKG_VERSION").to_string()),
                KeyValue::new("rsem.table".into(), table.to_string()),
                KeyValue::new("rsem.axes".into(), axes),
                KeyValue::new("rsem.config".into(), self.grid_json.clone()),
            ]))
            .build()
    }

    fn write_parquet(&self, path: &Path, table: &str, batch: &RecordBatch) -> Result<()> {
        let f = File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
        let mut w = ArrowWriter::try_new(f, batch.schema(), Some(self.props(table)))?;
        w.write(batch)
            .with_context(|| format!("cannot write {} (disk full?)", path.display()))?;
        let f = w
            .into_inner()
            .with_context(|| format!("cannot finish {} (disk full?)", path.display()))?;
        f.sync_all()
            .with_context(|| format!("cannot fsync {}", path.display()))?;
        Ok(())
    }

    /// Commit these records as one part. Runs already committed (by anyone) are dropped;
    /// returns how many were written.
    pub fn commit(&self, recs: &[RunRecord], shard: &str) -> Result<usize> {
        if recs.is_empty() {
            return Ok(0);
        }
        let _lock = self.lock()?;
        let done = self.committed()?;
        let fresh: Vec<RunRecord> = recs
            .iter()
            .filter(|r| !done.contains_key(&r.run_id))
            .cloned()
            .collect();
        if fresh.is_empty() {
            return Ok(0);
        }
        let first = fresh.iter().map(|r| r.run_id).min().expect("non-empty");
        let nonce = crate::rng::splitmix64(
            std::process::id() as u64
                ^ std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos() as u64)
                    .unwrap_or(0),
        );
        let part = format!("part-{first:08}-{:08x}", nonce as u32);
        let tmp = self.dir.join(".tmp");
        let batches = [
            (
                "test_returns",
                schema::test_returns_batch(&self.grid, &fresh),
            ),
            (
                "train_curves",
                schema::train_curves_batch(&self.grid, &fresh),
            ),
            ("runs", schema::runs_batch(&fresh)),
        ];
        for (table, b) in &batches {
            self.write_parquet(&tmp.join(format!("{table}-{part}.parquet")), table, b)?;
        }
        for (table, _) in &batches {
            let to = self.dir.join(table).join(format!("{part}.parquet"));
            fs::rename(tmp.join(format!("{table}-{part}.parquet")), &to)
                .with_context(|| format!("cannot rename into {}", to.display()))?;
            fsync_dir(&self.dir.join(table))?;
        }
        let entry = ManifestEntry {
            part: part.clone(),
            run_ids: fresh.iter().map(|r| r.run_id).collect(),
            shard: shard.to_string(),
            rsem_version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let json = serde_json::to_vec_pretty(&entry).expect("serialises");
        write_atomic(
            &tmp,
            &self.dir.join("manifest").join(format!("{part}.json")),
            &json,
        )?;
        fsync_dir(&self.dir.join("manifest"))?;
        Ok(fresh.len())
    }

    /// If every run of the grid is committed, (re)write `runs.parquet` from the `runs/`
    /// parts. Returns whether the dataset is complete.
    pub fn finalize(&self) -> Result<bool> {
        let _lock = self.lock()?;
        let done = self.committed()?;
        if done.len() as u64 != self.grid.n_runs() {
            return Ok(false);
        }
        let mut entries = self.manifest()?;
        entries.sort_by_key(|e| e.run_ids.iter().min().copied());
        let tmp = self.dir.join(".tmp").join("runs.parquet");
        let f = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        let mut w = ArrowWriter::try_new(f, schema::runs_schema(), Some(self.props("runs")))?;
        for e in &entries {
            let p = self.dir.join("runs").join(format!("{}.parquet", e.part));
            let file = File::open(&p).with_context(|| format!("cannot read {}", p.display()))?;
            for b in ParquetRecordBatchReaderBuilder::try_new(file)?.build()? {
                w.write(&b?)?;
            }
        }
        w.into_inner()?.sync_all()?;
        fs::rename(&tmp, self.dir.join("runs.parquet"))?;
        fsync_dir(&self.dir)?;
        Ok(true)
    }
}

/// Read `DIR/manifest/*.json` without opening the dataset (for `rsem status`).
pub fn read_manifest(dir: &Path) -> Result<Vec<ManifestEntry>> {
    let mdir = dir.join("manifest");
    let mut out = Vec::new();
    if !mdir.is_dir() {
        return Ok(out);
    }
    let mut paths: Vec<PathBuf> = fs::read_dir(&mdir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    for p in paths {
        let text =
            fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
        let e: ManifestEntry = serde_json::from_str(&text)
            .with_context(|| format!("corrupt manifest entry {}", p.display()))?;
        out.push(e);
    }
    Ok(out)
}
