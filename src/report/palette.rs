//! The planners' colours in figures: a registered planner's place in the registry picks its
//! colour, so a planner keeps it in every figure; [`Palette`] colours the planners of one report,
//! those run from outside the app included.

use plotters::style::RGBColor;

use crate::planners::PlannerRegistry;

/// A registry's planners' colours.
pub trait PlannerColours {
    /// Its colour in figures: its place in the registry picks it from a fixed palette, so a
    /// planner keeps its colour in every figure (black for an unregistered one; a report colours
    /// those with [`Palette`]).
    fn colour(&self, name: &str) -> RGBColor;
}

impl PlannerColours for PlannerRegistry {
    fn colour(&self, name: &str) -> RGBColor {
        self.position(name).map_or(RGBColor(0, 0, 0), |i| PALETTE[i % PALETTE.len()])
    }
}

/// Tableau-10, reordered so the paper's baselines and ScreenedNBV take its first three.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(127, 127, 127),
    RGBColor(148, 103, 189),
    RGBColor(214, 39, 40),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The colours of the planners in one report. A registered planner keeps its registry colour
/// ([`PlannerColours::colour`]); a planner run from outside the app (a Python planner's label) takes the next
/// colour no registered planner uses, in name order, so it is drawn in colour and told apart
/// from the others of the same figure.
#[derive(Clone, Debug)]
pub struct Palette(std::collections::BTreeMap<String, RGBColor>);

impl Palette {
    /// Colours for the planners `names` (repeats allowed), with `registry`'s own.
    pub fn of<'a>(registry: &PlannerRegistry, names: impl IntoIterator<Item = &'a str>) -> Self {
        let names: std::collections::BTreeSet<&str> = names.into_iter().collect();
        let registered = registry.names().len();
        let mut free = (registered..).map(|i| PALETTE[i % PALETTE.len()]);
        Self(
            names
                .into_iter()
                .map(|n| {
                    (
                        n.to_string(),
                        if registry.get(n).is_some() { registry.colour(n) } else { free.next().expect("endless") },
                    )
                })
                .collect(),
        )
    }

    /// The colour of planner `name` (black for a name the palette was not made with).
    pub fn colour(&self, name: &str) -> RGBColor {
        self.0.get(name).copied().unwrap_or(RGBColor(0, 0, 0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planners::builtin;

    #[test]
    fn planners_from_outside_the_app_get_colours_of_their_own() {
        let r = builtin();
        let palette = Palette::of(&r, ["gradient", "my_ppo", "my_bandit", "gradient"]);
        assert_eq!(palette.colour("gradient"), r.colour("gradient"));
        let used: Vec<RGBColor> = r.names().iter().map(|n| r.colour(n)).collect();
        let (ppo, bandit) = (palette.colour("my_ppo"), palette.colour("my_bandit"));
        assert_ne!(ppo, bandit);
        for c in [ppo, bandit] {
            assert!(!used.contains(&c) && c != RGBColor(0, 0, 0), "{c:?} is taken");
        }
    }
}
