//! `nbv`: headless gradient-based next-best-view planning for tomato-plant nodes. Everything
//! lives in the `nbv_app` library (over `nbv_lab`); this is its command line's entry point.

fn main() {
    nbv_app::cli::main()
}
