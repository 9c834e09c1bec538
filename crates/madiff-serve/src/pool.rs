//! The threads that do the service's heavy work (decoding, tracking, homographies, forecasts):
//! a fixed set, long-lived, so that each keeps its allocator's memory and its caches warm from
//! one frame to the next, taking jobs first come, first served. Each worker runs its jobs in its
//! own rayon pool of `inner` threads, so the data-parallel kernels inside a job (SIFT's row bands,
//! the model's products and scans) stay on that worker's threads instead of contending with the
//! other workers for one shared pool.
//!
//! [`SessionPool`] holds what those jobs share and must not hold two copies of: loaded models
//! that one job uses at a time (the hand tracker's ONNX sessions), as many as there are workers.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Condvar, Mutex};

type Job = Box<dyn FnOnce() + Send>;

/// A fixed pool of worker threads.
pub struct ComputePool {
    tx: Mutex<mpsc::Sender<Job>>,
    threads: usize,
}

impl ComputePool {
    /// `threads` workers (at least one), each with `inner` threads (at least one) for the
    /// parallel kernels of its jobs.
    pub fn new(threads: usize, inner: usize) -> Self {
        let (tx, rx) = mpsc::channel::<Job>();
        let rx = Arc::new(Mutex::new(rx));
        let threads = threads.max(1);
        for i in 0..threads {
            let rx = rx.clone();
            let spawned = std::thread::Builder::new().name(format!("madiff-work-{i}")).spawn(move || {
                let serve = || loop {
                    let job = match rx.lock() {
                        Ok(r) => r.recv(),
                        Err(_) => return,
                    };
                    match job {
                        Ok(job) => job(),
                        Err(_) => return,
                    }
                };
                // This thread is the pool's first thread: jobs run here, and their parallel
                // kernels on it and the pool's other `inner - 1` threads.
                let built = rayon::ThreadPoolBuilder::new()
                    .num_threads(inner.max(1))
                    .use_current_thread()
                    .thread_name(move |j| format!("madiff-work-{i}.{j}"))
                    .build();
                match built {
                    Ok(pool) => pool.install(serve),
                    Err(e) => {
                        tracing::warn!("worker {i}: no pool of {inner} threads ({e}); using the shared pool");
                        serve()
                    }
                }
            });
            if let Err(e) = spawned {
                tracing::error!("cannot start worker thread {i}: {e}");
            }
        }
        Self { tx: Mutex::new(tx), threads }
    }

    /// Worker threads.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `f` on a worker and waits for its result; `None` if the job panicked or the pool is
    /// gone (the panic stays inside the job).
    pub async fn run<T: Send + 'static>(&self, f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job: Job = Box::new(move || {
            let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
            if let Ok(v) = out {
                let _ = tx.send(v);
            }
        });
        self.tx.lock().ok()?.send(job).ok()?;
        rx.await.ok()
    }
}

/// Loads one session of a [`SessionPool`].
type Loader<T> = Box<dyn Fn() -> Result<T, String> + Send + Sync>;

/// At most `capacity` sessions of something costly to load (a model), each lent to one job at a
/// time: loaded when first needed (or up front with [`SessionPool::preload`]), returned to the
/// pool after each use, and never more than `capacity` of them however many streams use them.
/// With a capacity of the number of workers a job never waits for one.
pub struct SessionPool<T> {
    idle: Mutex<Vec<T>>,
    returned: Condvar,
    /// Sessions in existence: idle or lent.
    loaded: AtomicUsize,
    capacity: usize,
    load: Loader<T>,
}

/// Gives a lent session back to its pool, or, where the job using it panicked, forgets it (its
/// state is unknown) so that a fresh one can be loaded.
struct Lent<'a, T> {
    pool: &'a SessionPool<T>,
    session: Option<T>,
}

impl<T> Drop for Lent<'_, T> {
    fn drop(&mut self) {
        match self.session.take() {
            Some(s) if !std::thread::panicking() => {
                if let Ok(mut idle) = self.pool.idle.lock() {
                    idle.push(s);
                }
            }
            _ => {
                self.pool.loaded.fetch_sub(1, Ordering::SeqCst);
            }
        }
        self.pool.returned.notify_one();
    }
}

impl<T> SessionPool<T> {
    /// A pool of at most `capacity` (at least 1) sessions made by `load`.
    pub fn new(capacity: usize, load: impl Fn() -> Result<T, String> + Send + Sync + 'static) -> Self {
        Self {
            idle: Mutex::new(Vec::new()),
            returned: Condvar::new(),
            loaded: AtomicUsize::new(0),
            capacity: capacity.max(1),
            load: Box::new(load),
        }
    }

    /// Sessions loaded so far (idle or lent).
    pub fn loaded(&self) -> usize {
        self.loaded.load(Ordering::SeqCst)
    }

    /// The most sessions the pool loads.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Loads every session now, so that no job waits for a load; returns how many exist.
    pub fn preload(&self) -> Result<usize, String> {
        while self.loaded() < self.capacity {
            self.loaded.fetch_add(1, Ordering::SeqCst);
            match (self.load)() {
                Ok(s) => {
                    if let Ok(mut idle) = self.idle.lock() {
                        idle.push(s);
                    }
                }
                Err(e) => {
                    self.loaded.fetch_sub(1, Ordering::SeqCst);
                    return Err(e);
                }
            }
        }
        Ok(self.loaded())
    }

    /// Runs `f` on a session: an idle one, a newly loaded one while fewer than the capacity
    /// exist, or else the first one given back. The error is the loader's.
    pub fn with<R>(&self, f: impl FnOnce(&mut T) -> R) -> Result<R, String> {
        let session = {
            let mut idle = self.idle.lock().map_err(|_| "the session pool is poisoned".to_string())?;
            loop {
                if let Some(s) = idle.pop() {
                    break Some(s);
                }
                if self.loaded.load(Ordering::SeqCst) < self.capacity {
                    // Reserved under the lock, loaded outside it.
                    self.loaded.fetch_add(1, Ordering::SeqCst);
                    break None;
                }
                idle = self.returned.wait(idle).map_err(|_| "the session pool is poisoned".to_string())?;
            }
        };
        let session = match session {
            Some(s) => s,
            None => match (self.load)() {
                Ok(s) => s,
                Err(e) => {
                    self.loaded.fetch_sub(1, Ordering::SeqCst);
                    self.returned.notify_one();
                    return Err(e);
                }
            },
        };
        let mut lent = Lent { pool: self, session: Some(session) };
        let out = f(lent.session.as_mut().expect("lent above"));
        drop(lent);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_are_shared_and_never_more_than_the_capacity() {
        let loads = Arc::new(AtomicUsize::new(0));
        let counted = loads.clone();
        let pool = Arc::new(SessionPool::new(2, move || {
            counted.fetch_add(1, Ordering::SeqCst);
            std::thread::sleep(std::time::Duration::from_millis(5));
            Ok::<Vec<u32>, String>(Vec::new())
        }));
        // 64 users, 8 at a time, each using a session for a moment.
        std::thread::scope(|s| {
            for t in 0..8u32 {
                let pool = pool.clone();
                s.spawn(move || {
                    for i in 0..8 {
                        pool.with(|v| {
                            v.push(t * 8 + i);
                            std::thread::sleep(std::time::Duration::from_millis(1));
                        })
                        .unwrap();
                    }
                });
            }
        });
        assert_eq!((loads.load(Ordering::SeqCst), pool.loaded()), (2, 2));
        let all: usize = (0..2).map(|_| pool.idle.lock().unwrap().pop().unwrap().len()).sum();
        assert_eq!(all, 64, "every use ran on one of the two sessions");
        // A failing loader leaves no session counted; a panic forgets the session it held.
        let failing: SessionPool<()> = SessionPool::new(3, || Err("no models".into()));
        assert_eq!(failing.with(|_| ()).unwrap_err(), "no models");
        assert_eq!((failing.loaded(), failing.preload().is_err()), (0, true));
        let pool = Arc::new(SessionPool::new(1, || Ok::<u8, String>(0)));
        assert_eq!(pool.preload(), Ok(1));
        let p = pool.clone();
        assert!(std::thread::spawn(move || p.with(|_| panic!("a bad job"))).join().is_err());
        assert_eq!(pool.loaded(), 0);
        assert_eq!(pool.with(|v| *v + 1), Ok(1));
    }

    #[test]
    fn jobs_run_on_the_pool_and_a_panic_stays_in_its_job() {
        let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
        let pool = ComputePool::new(2, 1);
        rt.block_on(async {
            let name = pool.run(|| std::thread::current().name().map(String::from)).await.unwrap();
            assert!(name.unwrap().starts_with("madiff-work-"));
            // A job's parallel kernels see the worker's own pool.
            assert_eq!(pool.run(rayon::current_num_threads).await, Some(1));
            assert_eq!(pool.run(|| 6 * 7).await, Some(42));
            let boom: Option<()> = pool.run(|| panic!("a bad job")).await;
            assert!(boom.is_none());
            // The worker that caught the panic still serves.
            let all: Vec<_> = futures_util::future::join_all((0..8).map(|i| pool.run(move || i * 2))).await;
            assert_eq!(all.into_iter().flatten().sum::<i32>(), 56);
        });
    }
}
