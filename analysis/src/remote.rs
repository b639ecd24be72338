//! The Parquet lake on object storage: `waam export --parquet s3://bucket/prefix` writes an
//! export there and `waam sql --runs s3://bucket/prefix` (and `waam serve`) query it, through
//! `object_store`. Credentials and endpoint come from the standard environment:
//! `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_REGION` (or
//! `AWS_DEFAULT_REGION`), `AWS_ENDPOINT_URL` for an S3-compatible server (MinIO, Ceph, moto)
//! and `AWS_ALLOW_HTTP=true` for one without TLS.
//!
//! Runs as MCAP files are read there too (`waam sql --runs s3://bucket/runs`): each log by
//! ranged requests of its footer, summary and the chunks a query needs ([`RemoteObject`]),
//! a range read again served from a block cache ([`BlockCache`]).
//!
//! Only `s3://` is built in (`gs://` and `az://` are named and refused: they need
//! object_store's `gcp` and `azure` features, not enabled).

use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use futures::TryStreamExt;
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as StorePath;
use object_store::{ObjectStore, ObjectStoreExt, WriteMultipart};

use waam_schemas::log::Source;

use crate::{Error, Result};

/// A prefix in a bucket and the store that holds it. Its calls run on a small runtime of
/// its own and are waited for, so they can be made from any thread, a query's included.
#[derive(Debug, Clone)]
pub struct Remote {
    /// `s3://bucket/prefix/`, as given (with one `/` at the end).
    pub url: String,
    /// `s3://bucket`: what DataFusion finds the store by.
    pub root: url::Url,
    pub prefix: StorePath,
    pub store: Arc<dyn ObjectStore>,
    io: Arc<IoRuntime>,
    /// Bytes fetched by the logs read through [`Remote::object`].
    fetched: Arc<AtomicU64>,
    /// The ranges the logs read lately ([`BlockCache`]).
    cache: Arc<std::sync::Mutex<BlockCache>>,
}

/// An object's location, a range's offset and its length.
type RangeKey = (String, u64, usize);

/// The byte ranges the logs of a [`Remote`] fetched lately, the least recently used let go
/// past [`BlockCache::BUDGET`] bytes. A log reads its summary once and each chunk it needs
/// whole (at its offset and length), so a range asked again is a chunk read again: by
/// another query, or another table of a shared chunk.
#[derive(Debug, Default)]
pub struct BlockCache {
    /// The bytes of each range, and when it was last used.
    ranges: std::collections::HashMap<RangeKey, (Arc<[u8]>, u64)>,
    bytes: usize,
    tick: u64,
    pub hits: u64,
}

impl BlockCache {
    /// 256 MiB: a few hundred of the writer's 4 MiB chunks (less, compressed).
    pub const BUDGET: usize = 256 << 20;

    fn get(&mut self, key: &RangeKey) -> Option<Arc<[u8]>> {
        self.tick += 1;
        let tick = self.tick;
        let (bytes, used) = self.ranges.get_mut(key)?;
        *used = tick;
        self.hits += 1;
        Some(bytes.clone())
    }

    fn put(&mut self, key: RangeKey, bytes: Arc<[u8]>) {
        if bytes.len() > Self::BUDGET {
            return;
        }
        self.tick += 1;
        self.bytes += bytes.len();
        if let Some((old, _)) = self.ranges.insert(key, (bytes, self.tick)) {
            self.bytes -= old.len();
        }
        while self.bytes > Self::BUDGET {
            let Some(oldest) = self.ranges.iter().min_by_key(|(_, v)| v.1).map(|(k, _)| k.clone())
            else {
                break;
            };
            if let Some((b, _)) = self.ranges.remove(&oldest) {
                self.bytes -= b.len();
            }
        }
    }
}

/// The runtime of a [`Remote`]'s requests, shut down without waiting when the last clone
/// goes (dropping a runtime inside another's task would panic).
#[derive(Debug)]
struct IoRuntime(Option<tokio::runtime::Runtime>);

impl Drop for IoRuntime {
    fn drop(&mut self) {
        if let Some(rt) = self.0.take() {
            rt.shutdown_background();
        }
    }
}

/// Parts of an upload (S3's least part is 5 MiB; the last may be shorter).
const PART_BYTES: usize = 8 << 20;

impl Remote {
    /// `location` as an object-store location, or `None` when it is a local path.
    pub fn parse(location: &str) -> Result<Option<Remote>> {
        let Some((scheme, _)) = location.split_once("://") else { return Ok(None) };
        let bad = |why: String| Error::Invalid(format!("{location}: {why}"));
        match scheme {
            "s3" | "s3a" => {}
            "gs" | "az" | "abfs" | "abfss" | "adl" => {
                return Err(bad(format!(
                    "{scheme}:// is not built into this waam (object_store's gcp and azure \
                     features are off); s3:// and S3-compatible servers are"
                )));
            }
            _ => {
                return Err(bad(format!(
                    "unknown scheme {scheme}://: expected s3://bucket/prefix or a local path"
                )));
            }
        }
        let url = url::Url::parse(location).map_err(|e| bad(e.to_string()))?;
        if url.host_str().is_none_or(str::is_empty) {
            return Err(bad("no bucket".into()));
        }
        // from_env reads AWS_ENDPOINT_URL (and AWS_ENDPOINT), AWS_REGION, AWS_ALLOW_HTTP;
        // requests to a custom endpoint are path-style (`endpoint/bucket/key`).
        let store = AmazonS3Builder::from_env()
            .with_url(location)
            .build()
            .map_err(|e| bad(e.to_string()))?;
        Self::with_store(location, Arc::new(store)).map(Some)
    }

    /// The prefix of `location` (`scheme://bucket/prefix`) in `store`.
    pub fn with_store(location: &str, store: Arc<dyn ObjectStore>) -> Result<Remote> {
        let bad = |why: String| Error::Invalid(format!("{location}: {why}"));
        let url = url::Url::parse(location).map_err(|e| bad(e.to_string()))?;
        let bucket =
            url.host_str().filter(|b| !b.is_empty()).ok_or_else(|| bad("no bucket".into()))?;
        let root = url::Url::parse(&format!("{}://{bucket}", url.scheme()))
            .map_err(|e| bad(e.to_string()))?;
        // The URL's path is percent-encoded: decoded once here, as DataFusion's listing decodes it.
        let prefix = StorePath::from_url_path(url.path()).map_err(|e| bad(e.to_string()))?;
        let io = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("waam-object-store")
            .enable_all()
            .build()
            .map_err(|e| bad(format!("cannot start the I/O runtime: {e}")))?;
        Ok(Remote {
            url: url.as_str().trim_end_matches('/').to_string() + "/",
            root,
            prefix,
            store,
            io: Arc::new(IoRuntime(Some(io))),
            fetched: Arc::new(AtomicU64::new(0)),
            cache: Arc::default(),
        })
    }

    /// Runs `f` on the I/O runtime and waits for its end.
    fn wait<T: Send + 'static>(&self, f: impl Future<Output = T> + Send + 'static) -> Result<T> {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let rt = self.io.0.as_ref().ok_or_else(|| self.stopped())?;
        rt.spawn(async move {
            let _ = tx.send(f.await);
        });
        rx.recv().map_err(|_| self.stopped())
    }

    fn stopped(&self) -> Error {
        Error::Invalid(format!("{}: the object-store runtime stopped", self.url))
    }

    /// The location of `rel` (`/`-separated) under the prefix.
    pub fn child(&self, rel: &str) -> StorePath {
        rel.split('/').filter(|p| !p.is_empty()).fold(self.prefix.clone(), |p, part| p.join(part))
    }

    /// The URL of `rel` under the prefix.
    pub fn url_of(&self, rel: &str) -> String {
        format!("{}{rel}", self.url)
    }

    /// The names of the "folders" right under the prefix, sorted.
    pub fn folders(&self) -> Result<Vec<String>> {
        let (store, prefix) = (self.store.clone(), self.prefix.clone());
        let list = self.wait(async move { store.list_with_delimiter(Some(&prefix)).await })?;
        let list = list.map_err(|e| self.err(e))?;
        let mut names: Vec<String> =
            list.common_prefixes.iter().filter_map(|p| p.filename().map(str::to_string)).collect();
        names.sort();
        Ok(names)
    }

    /// Every object under the prefix: its path relative to the prefix and its size, sorted.
    pub fn objects(&self) -> Result<Vec<(String, u64)>> {
        let (store, prefix) = (self.store.clone(), self.prefix.clone());
        let metas =
            self.wait(async move { store.list(Some(&prefix)).try_collect::<Vec<_>>().await })?;
        let metas = metas.map_err(|e| self.err(e))?;
        let mut out: Vec<(String, u64)> = metas
            .into_iter()
            .filter_map(|m| {
                let rel: Vec<String> = m
                    .location
                    .prefix_match(&self.prefix)?
                    .map(|p| p.as_ref().to_string())
                    .collect();
                Some((rel.join("/"), m.size))
            })
            .collect();
        out.sort();
        Ok(out)
    }

    /// Whether anything at all is stored under the prefix.
    pub fn is_empty(&self) -> Result<bool> {
        let (store, prefix) = (self.store.clone(), self.prefix.clone());
        let first = self.wait(async move { store.list(Some(&prefix)).try_next().await })?;
        Ok(first.map_err(|e| self.err(e))?.is_none())
    }

    /// Whether `rel` exists.
    pub fn exists(&self, rel: &str) -> Result<bool> {
        let (store, at) = (self.store.clone(), self.child(rel));
        match self.wait(async move { store.head(&at).await })? {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self.err(e)),
        }
    }

    /// The log at `rel` (of `len` bytes), read by ranged requests: the footer, the summary,
    /// then the chunks a query needs, never the whole object.
    pub fn object(&self, rel: &str, len: u64) -> RemoteObject {
        RemoteObject { remote: self.clone(), location: self.child(rel), len }
    }

    /// Bytes the logs of [`Remote::object`] have fetched so far.
    pub fn bytes_fetched(&self) -> u64 {
        self.fetched.load(Ordering::Relaxed)
    }

    /// Reads of the logs answered from the block cache, not the store.
    pub fn cache_hits(&self) -> u64 {
        self.cache.lock().map_or(0, |c| c.hits)
    }

    /// Uploads `files` (paths relative to `dir`, `/`-separated) in order, each in parts; on a
    /// failure removes what it uploaded and names the object.
    pub fn upload(&self, dir: &Path, files: &[String]) -> Result<u64> {
        let (this, dir, files) = (self.clone(), dir.to_path_buf(), files.to_vec());
        self.wait(async move { this.upload_all(&dir, &files).await })?
    }

    async fn upload_all(&self, dir: &Path, files: &[String]) -> Result<u64> {
        let mut done: Vec<StorePath> = Vec::new();
        let mut bytes = 0;
        for rel in files {
            let to = self.child(rel);
            match self.upload_one(&dir.join(rel), &to).await {
                Ok(n) => {
                    bytes += n;
                    done.push(to);
                }
                Err(e) => {
                    // The failed one too (a completion the server made but whose reply was
                    // lost leaves the object there), and the last first: the marker, when it
                    // was the one that failed, before the data.
                    done.push(to);
                    let mut left = Vec::new();
                    for p in done.iter().rev() {
                        match self.store.delete(p).await {
                            Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                            Err(d) => left.push(format!("{p} ({d})")),
                        }
                    }
                    let after = if left.is_empty() {
                        "what was uploaded is removed".to_string()
                    } else {
                        format!("could not remove {}", left.join(", "))
                    };
                    return Err(Error::Invalid(format!("{}{rel}: {e}; {after}", self.url)));
                }
            }
        }
        Ok(bytes)
    }

    async fn upload_one(&self, from: &Path, to: &StorePath) -> std::result::Result<u64, String> {
        use std::io::Read;
        let mut file = std::fs::File::open(from).map_err(|e| format!("{}: {e}", from.display()))?;
        let upload = self.store.put_multipart(to).await.map_err(|e| e.to_string())?;
        let mut writer = WriteMultipart::new_with_chunk_size(upload, PART_BYTES);
        let mut buf = vec![0u8; PART_BYTES];
        let mut total = 0u64;
        loop {
            let n = match file.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) => {
                    writer.abort().await.ok();
                    return Err(format!("{}: {e}", from.display()));
                }
            };
            // At most two parts in flight: memory stays bounded on a large partition.
            if let Err(e) = writer.wait_for_capacity(2).await {
                writer.abort().await.ok();
                return Err(e.to_string());
            }
            writer.write(&buf[..n]);
            total += n as u64;
        }
        // Every part in before the completion, so that a failed part aborts the upload
        // (finish aborts only when the completion itself fails).
        if let Err(e) = writer.wait_for_capacity(0).await {
            writer.abort().await.ok();
            return Err(e.to_string());
        }
        writer.finish().await.map_err(|e| e.to_string())?;
        Ok(total)
    }

    fn err(&self, e: object_store::Error) -> Error {
        Error::Invalid(format!("{}: {e}", self.url))
    }
}

/// An object's bytes through ranged GETs on its [`Remote`]'s runtime: a log reader's
/// [`Source`].
#[derive(Debug)]
pub struct RemoteObject {
    remote: Remote,
    location: StorePath,
    len: u64,
}

impl Source for RemoteObject {
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
        if buf.is_empty() {
            return Ok(());
        }
        let key = (self.location.to_string(), offset, buf.len());
        let cached = self.remote.cache.lock().ok().and_then(|mut c| c.get(&key));
        if let Some(bytes) = cached {
            buf.copy_from_slice(&bytes);
            return Ok(());
        }
        let (store, at) = (self.remote.store.clone(), self.location.clone());
        let end = offset + buf.len() as u64;
        let got = self.remote.wait(async move { store.get_range(&at, offset..end).await });
        let bytes = got.map_err(std::io::Error::other)?.map_err(std::io::Error::other)?;
        if bytes.len() != buf.len() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!("{} bytes asked at {offset}, {} returned", buf.len(), bytes.len()),
            ));
        }
        buf.copy_from_slice(&bytes);
        self.remote.fetched.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        if let Ok(mut c) = self.remote.cache.lock() {
            c.put(key, Arc::from(&bytes[..]));
        }
        Ok(())
    }

    fn size(&self) -> std::io::Result<u64> {
        Ok(self.len)
    }
}

/// Every file under `dir`, relative and `/`-separated, sorted.
pub fn files_under(dir: &Path) -> Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
        let entries = std::fs::read_dir(dir)
            .map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
        for e in entries {
            let path: PathBuf =
                e.map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?.path();
            if path.is_dir() {
                walk(root, &path, out)?;
            } else if let Ok(rel) = path.strip_prefix(root) {
                let parts: Vec<String> =
                    rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
                out.push(parts.join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_parse_to_a_bucket_and_prefix_or_are_refused_by_name() {
        assert!(Remote::parse("runs/lake").unwrap().is_none());
        let r = Remote::parse("s3://lab-bucket/waam/lake/").unwrap().unwrap();
        assert_eq!(r.url, "s3://lab-bucket/waam/lake/");
        assert_eq!(r.root.as_str(), "s3://lab-bucket");
        assert_eq!(r.prefix.as_ref(), "waam/lake");
        assert_eq!(
            r.child("weld_state/run_id=a/part-0.parquet").as_ref(),
            "waam/lake/weld_state/run_id=a/part-0.parquet"
        );
        let r = Remote::parse("s3://b").unwrap().unwrap();
        assert_eq!((r.url.as_str(), r.prefix.as_ref()), ("s3://b/", ""));
        for (bad, why) in
            [("gs://b/x", "gcp"), ("ftp://b/x", "unknown scheme"), ("s3:///x", "bucket")]
        {
            let e = Remote::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains(why), "{e}");
        }
    }
}
