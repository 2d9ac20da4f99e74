//! The `f64` functions that `core` lacks: the platform's (`f64::sqrt`, ...) with the `std`
//! feature, `libm`'s without it.

macro_rules! unary {
    ($($name:ident),*) => {$(
        #[cfg(feature = "std")]
        #[inline]
        pub(crate) fn $name(x: f64) -> f64 {
            x.$name()
        }
        #[cfg(not(feature = "std"))]
        #[inline]
        pub(crate) fn $name(x: f64) -> f64 {
            libm::$name(x)
        }
    )*};
}

unary!(sqrt, floor, ceil, round, tanh);
