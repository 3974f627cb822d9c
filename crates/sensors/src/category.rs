//! Grid categories: which bit of a cell means what (the single source of truth for the bit order).

/// What a shape is, as seen by the grid sensor; the discriminant is the bit index in a cell.
///
/// Bit `c` of a grid cell is set when a shape of the category with discriminant `c` touches the
/// cell, so a cell value is a multi-hot mask (`0` = free). The order is part of the observation
/// layout: the learner expands bit `c` to channel `c`. Changing it changes the observation
/// layout and needs a version bump of everything that exports it.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Category {
    /// Arena border walls (bit 0, mask `0x01`).
    Wall = 0,
    /// Obstacles that never move during an episode (bit 1, mask `0x02`).
    StaticObstacle = 1,
    /// Obstacles that travel and bounce (bit 2, mask `0x04`).
    MovingObstacle = 2,
    /// Catcher robots (bit 3, mask `0x08`).
    Catcher = 3,
    /// Flying observer robots (bit 4, mask `0x10`).
    Observer = 4,
    /// Communication (relay) robots (bit 5, mask `0x20`).
    Communication = 5,
    /// Runner robots, the ones being caught (bit 6, mask `0x40`).
    Runner = 6,
}

impl Category {
    /// Number of categories, i.e. of bits used in a cell (7; bit 7 is always zero).
    pub const COUNT: usize = 7;

    /// Every category in bit order: `ALL[c] as u8 == c`.
    pub const ALL: [Category; Category::COUNT] = [
        Category::Wall,
        Category::StaticObstacle,
        Category::MovingObstacle,
        Category::Catcher,
        Category::Observer,
        Category::Communication,
        Category::Runner,
    ];

    /// Bit index of this category in a cell, `0..COUNT`.
    pub const fn index(self) -> u8 {
        self as u8
    }

    /// Mask of this category in a cell: `1 << (self as u8)`.
    pub const fn bit(self) -> u8 {
        1 << (self as u8)
    }

    /// Stable snake_case name (used for channel names when exported), e.g. `"static_obstacle"`.
    pub const fn name(self) -> &'static str {
        match self {
            Category::Wall => "wall",
            Category::StaticObstacle => "static_obstacle",
            Category::MovingObstacle => "moving_obstacle",
            Category::Catcher => "catcher",
            Category::Observer => "observer",
            Category::Communication => "communication",
            Category::Runner => "runner",
        }
    }

    /// The category with bit index `index`, or `None` when `index >= COUNT`.
    pub const fn from_index(index: u8) -> Option<Category> {
        if (index as usize) < Category::COUNT {
            Some(Category::ALL[index as usize])
        } else {
            None
        }
    }

    /// The category called `name` (as returned by [`Category::name`]), or `None`.
    pub fn from_name(name: &str) -> Option<Category> {
        Category::ALL.into_iter().find(|c| c.name() == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_order_and_names_are_fixed() {
        let expected = [
            (Category::Wall, 0x01, "wall"),
            (Category::StaticObstacle, 0x02, "static_obstacle"),
            (Category::MovingObstacle, 0x04, "moving_obstacle"),
            (Category::Catcher, 0x08, "catcher"),
            (Category::Observer, 0x10, "observer"),
            (Category::Communication, 0x20, "communication"),
            (Category::Runner, 0x40, "runner"),
        ];
        assert_eq!(Category::ALL.len(), Category::COUNT);
        for (i, (cat, bit, name)) in expected.into_iter().enumerate() {
            assert_eq!(Category::ALL[i], cat);
            assert_eq!(cat as u8 as usize, i);
            assert_eq!(cat.index() as usize, i);
            assert_eq!(cat.bit(), bit);
            assert_eq!(cat.name(), name);
            assert_eq!(Category::from_index(i as u8), Some(cat));
            assert_eq!(Category::from_name(name), Some(cat));
        }
        assert_eq!(Category::from_index(7), None);
        assert_eq!(Category::from_name("tree"), None);
    }

    #[test]
    fn categories_fit_in_one_byte_without_overlap() {
        let all = Category::ALL.iter().fold(0u8, |acc, c| {
            assert_eq!(acc & c.bit(), 0);
            acc | c.bit()
        });
        assert_eq!(all, 0x7f);
    }
}
