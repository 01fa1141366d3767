//! `nbv`: headless gradient-based next-best-view planning for tomato-plant nodes. Everything
//! lives in the `nbv_lab` library; this is its command line's entry point.

fn main() {
    nbv_lab::cli::main()
}
