//! Whether this CPU and OS run AMX bf16 tile products. Shared by the crate
//! ([`super::bf16_available`]) and its build script, which marks the bf16 tests ignored when the
//! machine that builds them has no AMX, so that `cargo test` lists them as not run.

/// CPUID.(7,0).EDX bits 22 (AMX-BF16) and 24 (AMX-TILE), then Linux's per-process permission
/// for the tile state (arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)).
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
pub fn detect() -> bool {
    let edx = std::arch::x86_64::__cpuid_count(7, 0).edx;
    if edx & (1 << 22) == 0 || edx & (1 << 24) == 0 {
        return false;
    }
    let ret: i64;
    // SAFETY: the arch_prctl system call (158) reads two integer arguments and touches no memory.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") 158i64 => ret,
            in("rdi") 0x1023i64,
            in("rsi") 18i64,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack)
        );
    }
    ret == 0
}

/// No AMX off x86-64 Linux.
#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
pub fn detect() -> bool {
    false
}
