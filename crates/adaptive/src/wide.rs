//! The step's heaviest kernels are compiled twice, portable and for AVX2 + FMA, and the
//! wide build is picked at run time on CPUs that have it. The wide build fuses each
//! multiply-add (one rounding instead of two), so its results differ from the portable
//! build's in the last bits; a machine always takes the same build, so the daemon and the
//! offline experiment on it still agree bit for bit.

/// Defines the method `$name(&self or &mut self, ...)` that runs `$portable::<M: MulAdd>` (an
/// `#[inline(always)]` method) in its wide build with fused multiply-adds when the CPU allows.
macro_rules! wide_kernel {
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $wide:ident => $portable:ident(
        &mut $this:ident $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty) => {
        $(#[$doc])*
        $vis fn $name(&mut $this $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if $crate::wide::available() {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                return unsafe { $this.$wide($($arg),*) };
            }
            $this.$portable::<$crate::wide::Twice>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $wide(&mut $this $(, $arg: $ty)*) -> $ret {
            $this.$portable::<$crate::wide::Fused>($($arg),*)
        }
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident / $wide:ident => $portable:ident(
        &$this:ident $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty) => {
        $(#[$doc])*
        $vis fn $name(&$this $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if $crate::wide::available() {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                return unsafe { $this.$wide($($arg),*) };
            }
            $this.$portable::<$crate::wide::Twice>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $wide(&$this $(, $arg: $ty)*) -> $ret {
            $this.$portable::<$crate::wide::Fused>($($arg),*)
        }
    };
}
pub(crate) use wide_kernel;

/// Whether this CPU runs the wide builds (std caches the answer after the first query).
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn available() -> bool {
    #[cfg(test)]
    if PORTABLE_ONLY.get() {
        return false;
    }
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(test)]
thread_local! {
    static PORTABLE_ONLY: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with the portable builds on this thread, whatever the CPU.
#[cfg(test)]
pub(crate) fn portable_only<R>(f: impl FnOnce() -> R) -> R {
    PORTABLE_ONLY.set(true);
    let r = f();
    PORTABLE_ONLY.set(false);
    r
}

/// How a kernel computes a * b + c.
pub(crate) trait MulAdd {
    fn mul_add(a: f64, b: f64, c: f64) -> f64;
}

/// Rounded after the multiply and after the add (any CPU).
pub(crate) enum Twice {}

impl MulAdd for Twice {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// One fused multiply-add (only inside the wide build, where it is one instruction).
pub(crate) enum Fused {}

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}
