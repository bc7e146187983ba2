//! The stage kinds this program ships, assembled at the top like plugins: each area adds
//! its own kinds through its `register`, and the engine (`pipeline`) knows none of them.
//! The CLI, the benchmarks and the tests start from [`builtin`].

use crate::pipeline::Registry;

/// A registry with every shipped stage kind.
pub fn builtin() -> Registry {
    let mut r = Registry::new();
    crate::synthetic::register(&mut r);
    crate::object::register(&mut r);
    crate::synth::register(&mut r);
    crate::metrics::register(&mut r);
    crate::sim::register(&mut r, Some(crate::rl::load_policy));
    crate::rl::register(&mut r);
    crate::refine::register(&mut r);
    crate::generate::register(&mut r);
    r
}
