//! What a node is: the two classes the detector tells apart (paper §IV-A).
//!
//! Pixels and voxels carry an `Option<NodeClass>`, `None` being background; it takes one byte,
//! like the `i8` it replaces, and orders background before fruit before leaf nodes, which the
//! fusion's tie-break between equally confident labels relies on.

use serde::{Deserialize, Serialize};

/// The class of a plant node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, strum::IntoStaticStr)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum NodeClass {
    /// Where a truss's peduncle meets the stem.
    Fruit,
    /// Where a leaf's petiole meets the stem.
    Leaf,
}

impl NodeClass {
    /// Both classes, in vote-index order.
    pub const ALL: [NodeClass; 2] = [NodeClass::Fruit, NodeClass::Leaf];

    /// The name results and the Python package use (`fruit`, `leaf`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Index into per-class arrays (fruit 0, leaf 1).
    pub fn index(self) -> usize {
        self as usize
    }

    /// The class a detector that confuses classes reports instead.
    pub fn other(self) -> NodeClass {
        match self {
            NodeClass::Fruit => NodeClass::Leaf,
            NodeClass::Leaf => NodeClass::Fruit,
        }
    }

    /// Human-readable name: `fruit node`, `leaf node`.
    pub fn label(self) -> &'static str {
        match self {
            NodeClass::Fruit => "fruit node",
            NodeClass::Leaf => "leaf node",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn background_orders_first_and_fits_a_byte() {
        assert!(None < Some(NodeClass::Fruit) && Some(NodeClass::Fruit) < Some(NodeClass::Leaf));
        assert_eq!(std::mem::size_of::<Option<NodeClass>>(), 1);
        assert_eq!(NodeClass::ALL.map(NodeClass::index), [0, 1]);
        assert_eq!(NodeClass::Fruit.other(), NodeClass::Leaf);
    }
}
