//! The bounded fuzz run: every target's seeds, kept regression inputs and
//! `MADIFF_FUZZ_CASES` seeded mutants (default 2000 per target in the default suite;
//! `scripts/ci-fuzz.sh` runs more). A panic, a slow case or a case holding too much memory fails
//! the test, printing the input and where it was written.

use madiff_fuzz::harness::{self, Options, Problem};
use madiff_fuzz::{corpus, targets};

#[global_allocator]
static ALLOC: madiff_fuzz::alloc::Counting = madiff_fuzz::alloc::Counting;

/// Mutants per target when `MADIFF_FUZZ_CASES` is unset.
const DEFAULT_CASES: usize = 2000;

fn out_dir() -> std::path::PathBuf {
    std::env::var_os("MADIFF_FUZZ_OUT")
        .map(Into::into)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("madiff-fuzz"))
}

fn fuzz(name: &str) {
    let target = targets::target(name).expect("target exists");
    if let Ok(only) = std::env::var("MADIFF_FUZZ_TARGET") {
        if only != name {
            println!("skipped: MADIFF_FUZZ_TARGET={only}");
            return;
        }
    }
    let mut opts = Options::from_env(DEFAULT_CASES);
    opts.out_dir = Some(out_dir());
    if let Some(case) = std::env::var("MADIFF_FUZZ_DUMP").ok().and_then(|c| c.parse().ok()) {
        let input = harness::input_of(target, opts.seed, case).expect("the case exists");
        let p = out_dir().join(name).join(format!("case-{case}"));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, &input).unwrap();
        println!("wrote case {case} of {name} ({} bytes) to {}", input.len(), p.display());
        return;
    }
    let r = harness::run(target, &opts);
    println!(
        "{name}: {} cases ({} seeds + {} mutants, seed {:#x}), {} accepted, peak {} KiB per case, {:.1} s",
        r.cases,
        r.seeds,
        r.cases - r.seeds,
        opts.seed,
        r.accepted,
        r.peak_bytes >> 10,
        r.elapsed.as_secs_f64()
    );
    assert!(r.seeds > 0, "{name}: no seed inputs found (fixtures moved?)");
    if !r.findings.is_empty() {
        let lines: Vec<String> = r
            .findings
            .iter()
            .map(|f| {
                let what = match &f.problem {
                    Problem::Panic(m) => format!("panicked: {m}"),
                    Problem::Slow(d) => format!("took {d:?}"),
                    Problem::Memory(b) => format!("held {} MiB", b >> 20),
                };
                let at = f.saved.as_ref().map(|p| p.display().to_string()).unwrap_or_default();
                format!("  case {} {what}\n    input {} → {at}", f.case, harness::preview(&f.input))
            })
            .collect();
        panic!("{name}: {} finding(s):\n{}", r.findings.len(), lines.join("\n"));
    }
}

macro_rules! fuzz_tests {
    ($($t:ident),* $(,)?) => {
        $(
            #[test]
            fn $t() {
                fuzz(stringify!($t));
            }
        )*
    };
}

fuzz_tests!(
    pickle,
    npy,
    safetensors,
    pth_zip,
    pth_pickle,
    torch_legacy,
    csv,
    epic,
    oct,
    image,
    experiment_toml
);

#[test]
fn every_target_has_a_test_and_seeds() {
    let tested = [
        "pickle",
        "npy",
        "safetensors",
        "pth_zip",
        "pth_pickle",
        "torch_legacy",
        "csv",
        "epic",
        "oct",
        "image",
        "experiment_toml",
    ];
    for t in targets::TARGETS {
        assert!(tested.contains(&t.name), "target {} has no test", t.name);
        assert!(!corpus::seeds(t.name).is_empty(), "target {} has no seeds", t.name);
    }
}

/// Every kept regression input, run alone: none may panic, be slow or hold too much memory.
#[test]
fn regressions_stay_fixed() {
    let mut n = 0;
    for (i, t) in targets::TARGETS.iter().enumerate() {
        for (file, input) in corpus::regressions(t.name) {
            if let Err(p) = harness::run_one(i, t, 0, &input) {
                panic!("regression {}/{file}: {p:?}", t.name);
            }
            n += 1;
        }
    }
    println!("{n} regression inputs replayed");
}
