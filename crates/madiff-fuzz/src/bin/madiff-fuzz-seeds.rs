//! Writes every target's seed inputs (fixtures and kept regressions) as a libFuzzer corpus:
//! `madiff-fuzz-seeds DIR` fills `DIR/<target>/seed-<n>`.

fn main() {
    let Some(dir) = std::env::args_os().nth(1).map(std::path::PathBuf::from) else {
        eprintln!("usage: madiff-fuzz-seeds DIR");
        std::process::exit(2);
    };
    for t in madiff_fuzz::TARGETS {
        let d = dir.join(t.name);
        if let Err(e) = std::fs::create_dir_all(&d) {
            eprintln!("{}: {e}", d.display());
            std::process::exit(1);
        }
        let seeds = madiff_fuzz::corpus::seeds(t.name);
        for (i, s) in seeds.iter().enumerate() {
            let p = d.join(format!("seed-{i}"));
            if let Err(e) = std::fs::write(&p, s) {
                eprintln!("{}: {e}", p.display());
                std::process::exit(1);
            }
        }
        println!("{}: {} seeds in {}", t.name, seeds.len(), d.display());
    }
}
