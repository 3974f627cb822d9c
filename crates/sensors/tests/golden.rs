//! Golden grids written out by hand: frame convention, rotation, categories, clipping, skip, tangency.

use corral_sensors::{Category, GridPose, GridSpec, ItemId, Scene, Shape, NORTH_UP, TOUCH_EPSILON};

const O: u8 = 0;
const W: u8 = Category::Wall.bit();
const S: u8 = Category::StaticObstacle.bit();
const M: u8 = Category::MovingObstacle.bit();
const C: u8 = Category::Catcher.bit();
const B: u8 = Category::Observer.bit();
const K: u8 = Category::Communication.bit();
const R: u8 = Category::Runner.bit();

/// Sensor at the world origin facing +x: forward = world x, left = world y.
const ORIGIN: GridPose = GridPose::new(0.0, 0.0, 0.0);

/// 6×6 window of 1 m cells: row r covers forward [2 − r, 3 − r], col c covers left [2 − c, 3 − c].
const SIX: GridSpec = GridSpec { size: 6, cell: 1.0 };

fn render(scene: &Scene, spec: GridSpec, pose: GridPose, skip: Option<ItemId>) -> Vec<u8> {
    let mut out = vec![0xAA; spec.size * spec.size];
    scene.render(&spec, pose, skip, &mut out);
    out
}

fn show(grid: &[u8], n: usize) -> String {
    grid.chunks(n)
        .map(|row| row.iter().map(|b| format!("{b:02x} ")).collect::<String>() + "\n")
        .collect()
}

fn assert_grid(actual: &[u8], expected: &[u8], n: usize) {
    assert_eq!(actual.len(), n * n);
    assert!(
        actual == expected,
        "grid mismatch\nexpected:\n{}actual:\n{}",
        show(expected, n),
        show(actual, n)
    );
}

/// World point at `forward`, `left` metres in the frame of a sensor at `pose`.
fn robot_to_world(pose: GridPose, forward: f32, left: f32) -> [f32; 2] {
    let (s, c) = pose.theta.sin_cos();
    [
        pose.x + c * forward - s * left,
        pose.y + s * forward + c * left,
    ]
}

fn disc(center: [f32; 2], radius: f32) -> Shape {
    Shape::Disc { center, radius }
}

fn rect(center: [f32; 2], half_extents: [f32; 2], angle: f32) -> Shape {
    Shape::Box {
        center,
        half_extents,
        angle,
    }
}

/// The grid turned 90° clockwise: `out[col][n - 1 - row] = grid[row][col]`.
fn rotate_cw(grid: &[u8], n: usize) -> Vec<u8> {
    let mut out = vec![0; n * n];
    for row in 0..n {
        for col in 0..n {
            out[col * n + (n - 1 - row)] = grid[row * n + col];
        }
    }
    out
}

#[test]
fn wall_ahead_fills_front_row() {
    let mut scene = Scene::new();
    scene.push_static(rect([2.5, 0.0], [0.25, 10.0], 0.0), Category::Wall);
    #[rustfmt::skip]
    let expected = [
        W, W, W, W, W, W,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn wall_on_left_fills_left_column() {
    let mut scene = Scene::new();
    scene.push_static(rect([0.0, 2.6], [10.0, 0.2], 0.0), Category::Wall);
    #[rustfmt::skip]
    let expected = [
        W, O, O, O, O, O,
        W, O, O, O, O, O,
        W, O, O, O, O, O,
        W, O, O, O, O, O,
        W, O, O, O, O, O,
        W, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn box_at_offset_marks_exactly_its_cells() {
    // forward [-0.3, 1.3] -> rows 1..=3; left [-2.4, -0.6] -> cols 3..=5.
    let mut scene = Scene::new();
    scene.push_static(rect([0.5, -1.5], [0.8, 0.9], 0.0), Category::StaticObstacle);
    #[rustfmt::skip]
    let expected = [
        O, O, O, O, O, O,
        O, O, O, S, S, S,
        O, O, O, S, S, S,
        O, O, O, S, S, S,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn robot_behind_is_drawn_in_rear_rows() {
    // forward [-2.6, -1.6] -> rows 4, 5; left [-0.2, 0.8] -> cols 2, 3.
    let mut scene = Scene::new();
    scene.push_dynamic(disc([-2.1, 0.3], 0.5), Category::Catcher);
    #[rustfmt::skip]
    let expected = [
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, C, C, O, O,
        O, O, C, C, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn rotated_heading_moves_shapes_with_the_robot() {
    let pose = GridPose::new(1.0, 2.0, 30f32.to_radians());
    let mut scene = Scene::new();
    // Runner 1.5 m ahead, 0.5 m to the right -> cell (1, 3).
    scene.push_dynamic(disc(robot_to_world(pose, 1.5, -0.5), 0.3), Category::Runner);
    // Box aligned with the heading, 1.5 m behind and 1.5 m to the left -> cell (4, 1).
    scene.push_static(
        rect(robot_to_world(pose, -1.5, 1.5), [0.3, 0.3], pose.theta),
        Category::StaticObstacle,
    );
    #[rustfmt::skip]
    let expected = [
        O, O, O, O, O, O,
        O, O, O, R, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, S, O, O, O, O,
        O, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, pose, None), &expected, 6);
}

#[test]
fn heading_rotates_world_box_into_diamond() {
    // A world-aligned 1 m square seen from a 45° heading is a diamond of half diagonal 0.707 m
    // centred at (forward 1.5, left 1.5): it reaches the four edge-neighbours of cell (1, 1) but
    // not its diagonal neighbours.
    let pose = GridPose::new(-3.0, 4.0, 45f32.to_radians());
    let mut scene = Scene::new();
    scene.push_static(
        rect(robot_to_world(pose, 1.5, 1.5), [0.5, 0.5], 0.0),
        Category::StaticObstacle,
    );
    #[rustfmt::skip]
    let expected = [
        O, S, O, O, O, O,
        S, S, S, O, O, O,
        O, S, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, pose, None), &expected, 6);
}

#[test]
fn ninety_degree_turn_rotates_grid() {
    let mut scene = Scene::new();
    scene.push_dynamic(disc([1.5, 0.5], 0.3), Category::Runner);
    scene.push_static(
        rect([-1.5, -2.0], [0.3, 0.4], 0.0),
        Category::StaticObstacle,
    );
    #[rustfmt::skip]
    let facing_east = [
        O, O, O, O, O, O,
        O, O, R, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, S, S,
        O, O, O, O, O, O,
    ];
    let east = render(&scene, SIX, ORIGIN, None);
    assert_grid(&east, &facing_east, 6);
    // Facing north the runner is 0.5 m ahead and 1.5 m to the right.
    #[rustfmt::skip]
    let facing_north = [
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, R, O,
        O, O, O, O, O, O,
        O, S, O, O, O, O,
        O, S, O, O, O, O,
    ];
    let north = render(&scene, SIX, GridPose::new(0.0, 0.0, NORTH_UP), None);
    assert_grid(&north, &facing_north, 6);
    assert_grid(&north, &rotate_cw(&east, 6), 6);

    // The same holds at any heading and position, for every shape kind.
    let mut scene = Scene::new();
    scene.push_static(rect([3.3, 1.1], [2.0, 0.6], 0.4), Category::Wall);
    scene.push_static(
        Shape::Segment {
            a: [-1.0, 5.0],
            b: [2.0, 3.1],
            half_width: 0.2,
        },
        Category::StaticObstacle,
    );
    scene.push_dynamic(disc([0.4, -1.7], 0.7), Category::Catcher);
    for (size, cell) in [(8, 0.9), (7, 1.1)] {
        let spec = GridSpec { size, cell };
        for k in 0..12 {
            let pose = GridPose::new(0.7, 1.3, 0.37 * k as f32);
            let turned = GridPose {
                theta: pose.theta + std::f32::consts::FRAC_PI_2,
                ..pose
            };
            let before = render(&scene, spec, pose, None);
            assert!(before.iter().any(|&b| b != 0));
            let after = render(&scene, spec, turned, None);
            assert_grid(&after, &rotate_cw(&before, size), size);
        }
    }
}

#[test]
fn cells_straddling_two_categories_carry_both_bits() {
    let mut scene = Scene::new();
    // Obstacle: forward [0.2, 0.8] (row 2), left [0.2, 1.4] (cols 1, 2).
    scene.push_static(rect([0.5, 0.8], [0.3, 0.6], 0.0), Category::StaticObstacle);
    // Catcher: forward [0.1, 0.9] (row 2), left [1.6, 2.4] (cols 0, 1).
    scene.push_dynamic(disc([0.5, 2.0], 0.4), Category::Catcher);
    #[rustfmt::skip]
    let expected = [
        O, O,     O, O, O, O,
        O, O,     O, O, O, O,
        C, S | C, S, O, O, O,
        O, O,     O, O, O, O,
        O, O,     O, O, O, O,
        O, O,     O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn shapes_just_outside_window_draw_nothing() {
    let mut scene = Scene::new();
    scene.push_dynamic(disc([3.6, 0.0], 0.5), Category::Runner); // ahead, 0.1 m short of the edge
    scene.push_static(rect([0.0, 3.3], [1.0, 0.2], 0.0), Category::Wall); // left, 0.1 m short
    scene.push_static(rect([-3.05, -1.0], [0.04, 5.0], 0.0), Category::Wall); // behind
                                                                              // Near the front-left corner: inside the bounding box of the corner cell, 0.024 m away from it.
    scene.push_dynamic(disc([3.3, 3.3], 0.4), Category::Catcher);
    scene.push_static(
        rect([1000.0, 0.0], [1.0, 1.0], 0.0),
        Category::StaticObstacle,
    ); // far away
    assert_grid(&render(&scene, SIX, ORIGIN, None), &[O; 36], 6);
}

#[test]
fn shapes_partly_inside_set_only_inside_cells() {
    let mut scene = Scene::new();
    // Crosses the right edge: left [-3.8, -2.2] -> col 5 only, without wrapping into row 3.
    scene.push_static(rect([0.5, -3.0], [0.3, 0.8], 0.0), Category::StaticObstacle);
    // Crosses the front edge: forward [2.7, 4.3] -> row 0, left [0.2, 0.8] -> col 2.
    scene.push_static(rect([3.5, 0.5], [0.8, 0.3], 0.0), Category::Wall);
    // Runs far past the back-left corner along the diagonal.
    scene.push_dynamic(
        Shape::Segment {
            a: [-1.5, 1.5],
            b: [-40.0, 40.0],
            half_width: 0.1,
        },
        Category::MovingObstacle,
    );
    #[rustfmt::skip]
    let expected = [
        O, O, W, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, S,
        O, O, O, O, O, O,
        M, M, O, O, O, O,
        M, M, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn segment_marks_cells_along_its_path() {
    // Centre line left = 1.2 - 0.24 forward, from forward -2.5 to 2.5, half width 0.1.
    let mut scene = Scene::new();
    scene.push_static(
        Shape::Segment {
            a: [-2.5, 1.8],
            b: [2.5, 0.6],
            half_width: 0.1,
        },
        Category::Wall,
    );
    #[rustfmt::skip]
    let expected = [
        O, O, W, O, O, O,
        O, W, W, O, O, O,
        O, W, W, O, O, O,
        O, W, O, O, O, O,
        O, W, O, O, O, O,
        O, W, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, None), &expected, 6);
}

#[test]
fn skip_omits_only_that_item() {
    let mut scene = Scene::new();
    let wall = scene.push_static(rect([-1.5, -1.5], [0.3, 0.3], 0.0), Category::Wall);
    let me = scene.push_dynamic(disc([0.0, 0.0], 0.5), Category::Catcher);
    let other = scene.push_dynamic(disc([1.5, 1.5], 0.3), Category::Runner);
    assert_eq!((wall.index(), me.index()), (0, 0));
    #[rustfmt::skip]
    let without_me = [
        O, O, O, O, O, O,
        O, R, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, O, O,
        O, O, O, O, W, O,
        O, O, O, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, ORIGIN, Some(me)), &without_me, 6);
    let mut with_me = without_me;
    for i in [14, 15, 20, 21] {
        with_me[i] = C;
    }
    assert_grid(&render(&scene, SIX, ORIGIN, None), &with_me, 6);
    assert_grid(&render(&scene, SIX, ORIGIN, Some(ItemId(999))), &with_me, 6);
    // Skipping the static item with the same index as `me` leaves `me` drawn.
    let mut without_wall = with_me;
    without_wall[4 * 6 + 4] = O;
    assert_grid(&render(&scene, SIX, ORIGIN, Some(wall)), &without_wall, 6);
    assert_ne!(render(&scene, SIX, ORIGIN, Some(other)), with_me);
}

#[test]
fn north_up_grid_is_world_aligned() {
    let pose = GridPose::new(10.0, 20.0, NORTH_UP);
    let mut scene = Scene::new();
    scene.push_dynamic(disc([10.5, 22.5], 0.3), Category::Runner); // 2.5 m north
    scene.push_dynamic(disc([7.5, 20.5], 0.3), Category::Catcher); // 2.5 m west
    scene.push_dynamic(disc([12.5, 19.5], 0.3), Category::Communication); // 2.5 m east
    scene.push_dynamic(disc([9.5, 17.5], 0.3), Category::Observer); // 2.5 m south
    #[rustfmt::skip]
    let expected = [
        O, O, O, R, O, O,
        O, O, O, O, O, O,
        C, O, O, O, O, O,
        O, O, O, O, O, K,
        O, O, O, O, O, O,
        O, O, B, O, O, O,
    ];
    assert_grid(&render(&scene, SIX, pose, None), &expected, 6);
}

#[test]
fn tangency_does_not_touch_but_overlap_beyond_epsilon_does() {
    // 4×4 window of 1 m cells: row r covers forward [1 − r, 2 − r], col c left [1 − c, 2 − c].
    let four = GridSpec { size: 4, cell: 1.0 };
    let only = |row: usize, col: usize, bit: u8| {
        let mut g = [O; 16];
        g[row * 4 + col] = bit;
        g
    };
    // A box exactly filling cell (0, 1) shares edges with (1, 1), (0, 0) and (0, 2): not touched.
    let mut scene = Scene::new();
    scene.push_static(rect([1.5, 0.5], [0.5, 0.5], 0.0), Category::StaticObstacle);
    assert_grid(&render(&scene, four, ORIGIN, None), &only(0, 1, S), 4);
    // Half an epsilon past the edges still does not touch the neighbours.
    let eps = TOUCH_EPSILON * four.cell;
    let mut scene = Scene::new();
    scene.push_static(
        rect([1.5, 0.5], [0.5 + 0.5 * eps, 0.5 + 0.5 * eps], 0.0),
        Category::StaticObstacle,
    );
    assert_grid(&render(&scene, four, ORIGIN, None), &only(0, 1, S), 4);
    // Two epsilons past the front/back edges touches the cell behind; past the side edges, the
    // cells on either side; past all four, also the diagonal neighbours (a 2ε × 2ε corner overlap
    // meets their inset squares).
    let grow = |df: f32, dl: f32| {
        let mut scene = Scene::new();
        scene.push_static(
            rect([1.5, 0.5], [0.5 + df, 0.5 + dl], 0.0),
            Category::StaticObstacle,
        );
        render(&scene, four, ORIGIN, None)
    };
    #[rustfmt::skip]
    let grown_forward = [
        O, S, O, O,
        O, S, O, O,
        O, O, O, O,
        O, O, O, O,
    ];
    assert_grid(&grow(2.0 * eps, 0.0), &grown_forward, 4);
    #[rustfmt::skip]
    let grown_sideways = [
        S, S, S, O,
        O, O, O, O,
        O, O, O, O,
        O, O, O, O,
    ];
    assert_grid(&grow(0.0, 2.0 * eps), &grown_sideways, 4);
    #[rustfmt::skip]
    let grown_both = [
        S, S, S, O,
        S, S, S, O,
        O, O, O, O,
        O, O, O, O,
    ];
    assert_grid(&grow(2.0 * eps, 2.0 * eps), &grown_both, 4);
    // A disc inscribed in cell (2, 3) is tangent to its neighbours: only its own cell.
    let mut scene = Scene::new();
    scene.push_dynamic(disc([-0.5, -1.5], 0.5), Category::Runner);
    assert_grid(&render(&scene, four, ORIGIN, None), &only(2, 3, R), 4);
}

#[test]
fn every_category_sets_its_documented_bit() {
    let expected = [O, W, S, M, C, B, K, R];
    assert_eq!(
        (1..8).map(|i| expected[i]).collect::<Vec<_>>(),
        Category::ALL.map(|c| 1u8 << c as u8).to_vec()
    );
    for category in Category::ALL {
        let mut scene = Scene::new();
        scene.push_dynamic(disc([0.5, 0.5], 0.2), category);
        let grid = render(&scene, SIX, ORIGIN, None);
        assert_eq!(
            grid[2 * 6 + 2],
            1 << (category as u8),
            "{}",
            category.name()
        );
        assert_eq!(grid.iter().filter(|&&b| b != 0).count(), 1);
    }
}

#[test]
fn odd_size_centres_robot_in_middle_cell() {
    let mut scene = Scene::new();
    scene.push_dynamic(disc([0.05, -0.1], 0.2), Category::Catcher);
    let mut expected = [O; 25];
    expected[2 * 5 + 2] = C;
    assert_grid(
        &render(&scene, GridSpec { size: 5, cell: 1.0 }, ORIGIN, None),
        &expected,
        5,
    );
}

#[test]
fn render_overwrites_stale_output() {
    let scene = Scene::new();
    let mut out = vec![0xFF; 36];
    scene.render(&SIX, ORIGIN, None, &mut out);
    assert!(out.iter().all(|&b| b == 0));
}

#[test]
fn non_finite_input_draws_nothing() {
    let mut scene = Scene::new();
    scene.push_static(rect([0.5, 0.5], [1.0, 1.0], 0.0), Category::Wall);
    let nan_pose = GridPose::new(f32::NAN, 0.0, 0.0);
    assert_grid(&render(&scene, SIX, nan_pose, None), &[O; 36], 6);
    let mut scene = Scene::new();
    scene.push_static(rect([0.5, 0.5], [f32::NAN, 1.0], 0.0), Category::Wall);
    scene.push_dynamic(disc([0.5, f32::INFINITY], 1.0), Category::Runner);
    scene.push_dynamic(
        Shape::Segment {
            a: [0.0, 0.0],
            b: [1.0, 1.0],
            half_width: -1.0,
        },
        Category::Runner,
    );
    assert_grid(&render(&scene, SIX, ORIGIN, None), &[O; 36], 6);
}
