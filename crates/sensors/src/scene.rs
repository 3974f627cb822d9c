//! The set of shapes a grid sensor sees (`Scene`), addressed by `ItemId`, and rendering.

use crate::category::Category;
use crate::grid::{GridFrame, GridPose, GridSpec};
use crate::raster;
use crate::shape::{Prepared, Shape};

/// Handle of one item in a [`Scene`].
///
/// One id space with a flag bit: a static item's id is its insertion index `i` (`0 ≤ i < 2³¹`),
/// a dynamic item's id is `i | ItemId::DYNAMIC_FLAG`, so a static and a dynamic id never compare
/// equal. An id stays valid until its list is cleared ([`Scene::clear_static`] /
/// [`Scene::clear_dynamic`]); after that the same value names the next item pushed at that index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ItemId(pub u32);

impl ItemId {
    /// Bit 31, set in the ids of dynamic items.
    pub const DYNAMIC_FLAG: u32 = 1 << 31;

    /// `true` for an item pushed with [`Scene::push_dynamic`].
    pub const fn is_dynamic(self) -> bool {
        self.0 & ItemId::DYNAMIC_FLAG != 0
    }

    /// Insertion index of the item within its list (static or dynamic).
    pub const fn index(self) -> usize {
        (self.0 & !ItemId::DYNAMIC_FLAG) as usize
    }
}

/// Shapes to draw: static items (set once per episode) and dynamic items (cleared and re-pushed
/// every step).
///
/// Clearing keeps the lists' capacity, so once the largest step has been seen, pushing and
/// rendering allocate nothing.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    statics: Vec<Prepared>,
    dynamics: Vec<Prepared>,
}

impl Scene {
    /// Empty scene.
    pub fn new() -> Self {
        Scene::default()
    }

    /// Empty scene with room for `statics` static and `dynamics` dynamic items.
    pub fn with_capacity(statics: usize, dynamics: usize) -> Self {
        Scene {
            statics: Vec::with_capacity(statics),
            dynamics: Vec::with_capacity(dynamics),
        }
    }

    /// Removes every static item (keeps capacity); their ids become free for reuse.
    pub fn clear_static(&mut self) {
        self.statics.clear();
    }

    /// Adds a static item (wall, obstacle) and returns its id (`ItemId(index)`).
    ///
    /// # Panics
    /// When the scene already holds 2³¹ static items.
    pub fn push_static(&mut self, shape: Shape, category: Category) -> ItemId {
        let id = Scene::next_id(self.statics.len(), 0);
        self.statics.push(Prepared::new(shape, category.bit()));
        id
    }

    /// Removes every dynamic item (keeps capacity); their ids become free for reuse.
    pub fn clear_dynamic(&mut self) {
        self.dynamics.clear();
    }

    /// Adds a dynamic item (robot, moving obstacle) and returns its id
    /// (`ItemId(index | DYNAMIC_FLAG)`).
    ///
    /// # Panics
    /// When the scene already holds 2³¹ dynamic items.
    pub fn push_dynamic(&mut self, shape: Shape, category: Category) -> ItemId {
        let id = Scene::next_id(self.dynamics.len(), ItemId::DYNAMIC_FLAG);
        self.dynamics.push(Prepared::new(shape, category.bit()));
        id
    }

    fn next_id(len: usize, flag: u32) -> ItemId {
        match u32::try_from(len) {
            Ok(i) if i < ItemId::DYNAMIC_FLAG => ItemId(i | flag),
            _ => panic!("corral-sensors Scene: more than 2^31 items in one list"),
        }
    }

    /// Number of items, static plus dynamic.
    pub fn len(&self) -> usize {
        self.statics.len() + self.dynamics.len()
    }

    /// `true` when the scene has no items.
    pub fn is_empty(&self) -> bool {
        self.statics.is_empty() && self.dynamics.is_empty()
    }

    /// Number of static items.
    pub fn static_len(&self) -> usize {
        self.statics.len()
    }

    /// Number of dynamic items.
    pub fn dynamic_len(&self) -> usize {
        self.dynamics.len()
    }

    /// Writes the N×N grid of a sensor at `pose` into `out` (`out[row * N + col]`, see the crate
    /// docs for the frame and the touch rule).
    ///
    /// Clears `out` first. `skip` is an item not to draw (the sensing robot's own disc); an id
    /// that names no item skips nothing. A non-finite `pose` gives an all-zero grid. Allocates
    /// nothing.
    ///
    /// # Panics
    /// When `out.len() != spec.size * spec.size` or when `spec` fails [`GridSpec::validate`]
    /// (the caller validates the spec and sizes its buffers once).
    pub fn render(&self, spec: &GridSpec, pose: GridPose, skip: Option<ItemId>, out: &mut [u8]) {
        if let Err(err) = spec.validate() {
            panic!("corral-sensors Scene::render: {err}");
        }
        assert!(
            out.len() == spec.len(),
            "corral-sensors Scene::render: output buffer holds {} bytes but a {n}x{n} grid needs {}",
            out.len(),
            spec.len(),
            n = spec.size,
        );
        out.fill(0);
        if !pose.is_finite() {
            return;
        }
        let frame = GridFrame::new(spec, pose);
        let (skip_static, skip_dynamic) = match skip {
            Some(id) if id.is_dynamic() => (usize::MAX, id.index()),
            Some(id) => (id.index(), usize::MAX),
            None => (usize::MAX, usize::MAX),
        };
        // PERF: every shape is rasterised analytically into the rotated window (statics too)
        // instead of sampling a pre-rasterised world bitmap: a few spans per shape cost far less
        // than N² bitmap lookups per grid.
        for (i, item) in self.statics.iter().enumerate() {
            if i != skip_static {
                raster::draw(item, &frame, out);
            }
        }
        for (i, item) in self.dynamics.iter().enumerate() {
            if i != skip_dynamic {
                raster::draw(item, &frame, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_and_dynamic_ids_are_distinct() {
        let mut scene = Scene::new();
        let disc = Shape::Disc {
            center: [0.0, 0.0],
            radius: 1.0,
        };
        let s0 = scene.push_static(disc, Category::Wall);
        let d0 = scene.push_dynamic(disc, Category::Runner);
        let s1 = scene.push_static(disc, Category::Wall);
        assert_eq!(s0, ItemId(0));
        assert_eq!(s1, ItemId(1));
        assert_eq!(d0, ItemId(ItemId::DYNAMIC_FLAG));
        assert_ne!(s0, d0);
        assert!(d0.is_dynamic() && !s0.is_dynamic());
        assert_eq!(d0.index(), 0);
        assert_eq!(
            (scene.len(), scene.static_len(), scene.dynamic_len()),
            (3, 2, 1)
        );
    }

    #[test]
    fn clearing_keeps_the_other_list_and_reuses_ids() {
        let mut scene = Scene::with_capacity(4, 4);
        let disc = Shape::Disc {
            center: [0.0, 0.0],
            radius: 1.0,
        };
        scene.push_static(disc, Category::Wall);
        scene.push_dynamic(disc, Category::Runner);
        scene.clear_dynamic();
        assert_eq!(scene.len(), 1);
        assert_eq!(
            scene.push_dynamic(disc, Category::Runner),
            ItemId(ItemId::DYNAMIC_FLAG)
        );
        scene.clear_static();
        scene.clear_dynamic();
        assert!(scene.is_empty());
    }

    #[test]
    #[should_panic(expected = "output buffer holds 10 bytes but a 4x4 grid needs 16")]
    fn wrong_buffer_size_panics_with_sizes() {
        let scene = Scene::new();
        let mut out = [0u8; 10];
        scene.render(
            &GridSpec { size: 4, cell: 1.0 },
            GridPose::new(0.0, 0.0, 0.0),
            None,
            &mut out,
        );
    }

    #[test]
    #[should_panic(expected = "grid cell size must be")]
    fn invalid_spec_panics_with_reason() {
        let scene = Scene::new();
        let mut out = [0u8; 16];
        scene.render(
            &GridSpec {
                size: 4,
                cell: -1.0,
            },
            GridPose::new(0.0, 0.0, 0.0),
            None,
            &mut out,
        );
    }
}
