//! The threads that do the service's heavy work (decoding, tracking, homographies, forecasts):
//! a fixed set, long-lived, so that each keeps its allocator's memory and its caches warm from
//! one frame to the next, taking jobs first come, first served. Each worker runs its jobs in its
//! own rayon pool of `inner` threads, so the data-parallel kernels inside a job (SIFT's row bands,
//! the model's products and scans) stay on that worker's threads instead of contending with the
//! other workers for one shared pool.

use std::sync::{mpsc, Arc, Mutex};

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

#[cfg(test)]
mod tests {
    use super::*;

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
