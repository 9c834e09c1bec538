//! The bounded mutation loop: every seed, then `cases` seeded mutants of the corpus, each run
//! under `catch_unwind` with its time and memory measured. A panic, a case slower than
//! [`SLOW`] or one holding more than [`MEMORY_LIMIT`] is a [`Finding`], kept with its input.

use std::cell::RefCell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Once};
use std::time::{Duration, Instant};

use crate::alloc;
use crate::corpus;
use crate::mutate::Mutator;
use crate::targets::{Target, TARGETS};

/// A case slower than this is a finding (a reader should take milliseconds on these inputs).
pub const SLOW: Duration = Duration::from_secs(2);

/// A case running longer than this stops the process (a hang), after naming the case.
pub const HANG: Duration = Duration::from_secs(60);

/// A case holding more than this many bytes at once is a finding: no input of the bounded run
/// is over 2 MiB, so this is a length field believed, not data read.
pub const MEMORY_LIMIT: usize = 256 << 20;

/// The most mutants kept as new bases (inputs a reader accepted).
const MAX_CORPUS: usize = 512;

/// What went wrong on one input.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// The reader panicked (message and place).
    Panic(String),
    /// The reader took this long.
    Slow(Duration),
    /// The reader held this many bytes at once.
    Memory(usize),
}

/// One input on which a reader misbehaved.
#[derive(Debug, Clone)]
pub struct Finding {
    /// The target's name.
    pub target: &'static str,
    /// The case number (seeds first, then mutants), to reproduce it with the same seed.
    pub case: usize,
    /// What happened.
    pub problem: Problem,
    /// The input.
    pub input: Vec<u8>,
    /// Where the input was written, if it was.
    pub saved: Option<PathBuf>,
}

/// The result of a bounded run of one target.
#[derive(Debug, Clone)]
pub struct Report {
    /// The target's name.
    pub target: &'static str,
    /// Inputs run (seeds and mutants).
    pub cases: usize,
    /// Inputs the reader accepted.
    pub accepted: usize,
    /// Seeds in the corpus.
    pub seeds: usize,
    /// Wall time of the run.
    pub elapsed: Duration,
    /// The largest number of bytes one case held.
    pub peak_bytes: usize,
    /// What went wrong.
    pub findings: Vec<Finding>,
}

thread_local! {
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Installs (once) a panic hook that records the message of panics inside fuzz cases instead
/// of printing them, and leaves other panics to the previous hook.
fn install_hook() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET.with(|q| q.get()) {
                let msg = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "(non-string payload)".into());
                let place =
                    info.location().map(|l| format!(" at {}:{}", l.file(), l.line())).unwrap_or_default();
                LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg}{place}")));
            } else {
                previous(info);
            }
        }));
    });
}

/// Runs `target` on one input: whether it was accepted, or the problem.
pub fn run_one(index: usize, target: &Target, case: usize, input: &[u8]) -> Result<bool, Problem> {
    install_hook();
    let start_live = alloc::live();
    alloc::begin_case(index, case);
    QUIET.with(|q| q.set(true));
    let t0 = Instant::now();
    let r = catch_unwind(AssertUnwindSafe(|| (target.run)(input)));
    let took = t0.elapsed();
    QUIET.with(|q| q.set(false));
    let peak = alloc::case_peak(start_live);
    match r {
        Err(_) => Err(Problem::Panic(LAST_PANIC.with(|p| p.borrow_mut().take()).unwrap_or_default())),
        Ok(_) if peak > MEMORY_LIMIT => Err(Problem::Memory(peak)),
        Ok(_) if took > SLOW => Err(Problem::Slow(took)),
        Ok(accepted) => Ok(accepted),
    }
}

/// Options of a bounded run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Mutants per target (after the seeds).
    pub cases: usize,
    /// Seed of the mutation stream.
    pub seed: u64,
    /// Where findings are written (`<dir>/<target>/case-<n>`); not written when `None`.
    pub out_dir: Option<PathBuf>,
    /// Stop a target after this many findings.
    pub max_findings: usize,
}

impl Options {
    /// Options from the environment: `MADIFF_FUZZ_CASES` (default `default_cases`),
    /// `MADIFF_FUZZ_SEED` (default 0x6d61_6469_6666) and `MADIFF_FUZZ_OUT`.
    pub fn from_env(default_cases: usize) -> Self {
        let num = |k: &str| std::env::var(k).ok().and_then(|v| v.trim().parse::<u64>().ok());
        Options {
            cases: num("MADIFF_FUZZ_CASES").map_or(default_cases, |n| n as usize),
            seed: num("MADIFF_FUZZ_SEED").unwrap_or(0x6d61_6469_6666),
            out_dir: std::env::var_os("MADIFF_FUZZ_OUT").map(PathBuf::from),
            max_findings: 5,
        }
    }
}

/// A watchdog that stops the process when one case of a target runs past [`HANG`].
struct Watchdog {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Watchdog {
    fn start(target: &'static str, case: Arc<AtomicU64>, started_ms: Arc<AtomicU64>, epoch: Instant) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                let since = epoch.elapsed().as_millis() as u64 - started_ms.load(Ordering::Relaxed);
                if since > HANG.as_millis() as u64 {
                    eprintln!(
                        "madiff-fuzz: target `{target}` case {} runs for over {HANG:?} (a hang); rerun with \
                         MADIFF_FUZZ_TARGET={target} MADIFF_FUZZ_DUMP={} to write its input",
                        case.load(Ordering::Relaxed),
                        case.load(Ordering::Relaxed)
                    );
                    std::process::abort();
                }
            }
        });
        Watchdog { stop, handle: Some(handle) }
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// The input of case `case` of `target` under `seed` (what [`run`] ran as that case), for
/// reproducing a case the process could not survive.
pub fn input_of(target: &Target, seed: u64, case: usize) -> Option<Vec<u8>> {
    let mut found = None;
    drive(target, seed, case + 1, |n, input| {
        if n == case {
            found = Some(input.to_vec());
        }
        Ok(true)
    });
    found
}

/// Generates the inputs of a run in order, handing each to `each` (which returns whether the
/// reader accepted it, or the problem); returns the number of inputs.
fn drive(
    target: &Target,
    seed: u64,
    total: usize,
    mut each: impl FnMut(usize, &[u8]) -> Result<bool, Problem>,
) -> usize {
    let seeds = corpus::seeds(target.name);
    let mut corpus: Vec<Vec<u8>> = seeds.clone();
    if corpus.is_empty() {
        corpus.push(Vec::new());
    }
    let n_seeds = corpus.len();
    let mut m = Mutator::new(seed ^ fnv(target.name), target.max_len);
    let mut n = 0;
    while n < total {
        let input = if n < seeds.len() {
            seeds[n].clone()
        } else {
            let a = m.rng().below(corpus.len());
            let b = m.rng().below(corpus.len());
            let (base, other) = (&corpus[a], &corpus[b]);
            m.mutate(base, other)
        };
        let accepted = each(n, &input).unwrap_or(false);
        if accepted && n >= seeds.len() && input.len() <= target.max_len {
            if corpus.len() < MAX_CORPUS {
                corpus.push(input);
            } else if n_seeds < MAX_CORPUS {
                let slot = n_seeds + m.rng().below(MAX_CORPUS - n_seeds);
                corpus[slot] = input;
            }
        }
        n += 1;
    }
    n
}

fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Runs every seed of `target` and then `opts.cases` mutants.
pub fn run(target: &'static Target, opts: &Options) -> Report {
    let index = TARGETS.iter().position(|t| t.name == target.name).unwrap_or(usize::MAX);
    let n_seeds = corpus::seeds(target.name).len();
    let epoch = Instant::now();
    let case_no = Arc::new(AtomicU64::new(0));
    let started = Arc::new(AtomicU64::new(0));
    let _dog = Watchdog::start(target.name, case_no.clone(), started.clone(), epoch);
    let mut findings = Vec::new();
    let (mut accepted, mut peak_bytes) = (0, 0);
    let total = n_seeds + opts.cases;
    let ran = drive(target, opts.seed, total, |n, input| {
        if findings.len() >= opts.max_findings {
            return Ok(false);
        }
        case_no.store(n as u64, Ordering::Relaxed);
        started.store(epoch.elapsed().as_millis() as u64, Ordering::Relaxed);
        let start_live = alloc::live();
        let r = run_one(index, target, n, input);
        peak_bytes = peak_bytes.max(alloc::case_peak(start_live));
        match &r {
            Ok(true) => accepted += 1,
            Ok(false) => {}
            Err(problem) => {
                let saved = opts.out_dir.as_deref().and_then(|d| save(d, target.name, n, input));
                findings.push(Finding {
                    target: target.name,
                    case: n,
                    problem: problem.clone(),
                    input: input.to_vec(),
                    saved,
                });
            }
        }
        r
    });
    Report {
        target: target.name,
        cases: ran,
        accepted,
        seeds: n_seeds,
        elapsed: epoch.elapsed(),
        peak_bytes,
        findings,
    }
}

fn save(dir: &Path, target: &str, case: usize, input: &[u8]) -> Option<PathBuf> {
    let d = dir.join(target);
    std::fs::create_dir_all(&d).ok()?;
    let p = d.join(format!("case-{case}"));
    std::fs::write(&p, input).ok()?;
    Some(p)
}

/// The first bytes of an input as escaped text, for messages.
pub fn preview(input: &[u8]) -> String {
    let head: String =
        input.iter().take(96).flat_map(|&b| std::ascii::escape_default(b)).map(char::from).collect();
    if input.len() > 96 {
        format!("{head}… ({} bytes)", input.len())
    } else {
        head
    }
}
