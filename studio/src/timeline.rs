//! The timeline strip: one cell per frame, coloured by its mask state (top half) and pose (bottom).

use eframe::egui;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskState {
    None,
    /// Propagated by the tracker.
    Tracked,
    /// Clicked by the user: never overwritten by tracking.
    Keyframe,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseState {
    None,
    /// Pose-free training under way: the frame has its virtual-camera pose.
    Virtual,
    /// The result's pose in the real camera.
    Real,
    /// A real pose that progressive training held at constant velocity (few matches, or a step that
    /// ran away): less sure than the others.
    Held,
    /// The optimiser lost track of the frame: its pose is not trusted (nor used for the texture).
    Lost,
}

impl PoseState {
    /// A result's state for a frame: its pose, and whether training lost or held it.
    pub fn of_result(has_pose: bool, lost: bool, held: bool) -> Self {
        match (has_pose, lost, held) {
            (_, true, _) => PoseState::Lost,
            (false, false, _) => PoseState::None,
            (true, false, true) => PoseState::Held,
            (true, false, false) => PoseState::Real,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameState {
    pub mask: MaskState,
    pub pose: PoseState,
}

fn mask_colour(s: MaskState) -> egui::Color32 {
    match s {
        MaskState::None => egui::Color32::from_gray(70),
        MaskState::Tracked => egui::Color32::from_rgb(60, 120, 220),
        MaskState::Keyframe => egui::Color32::from_rgb(240, 160, 40),
    }
}

fn pose_colour(s: PoseState) -> egui::Color32 {
    match s {
        PoseState::None => egui::Color32::from_gray(50),
        PoseState::Virtual => egui::Color32::from_rgb(70, 200, 220),
        PoseState::Real => egui::Color32::from_rgb(70, 190, 90),
        PoseState::Held => egui::Color32::from_rgb(210, 200, 70),
        PoseState::Lost => egui::Color32::from_rgb(220, 60, 60),
    }
}

/// Draws the strip; returns the frame the user clicked, if any.
pub fn strip(ui: &mut egui::Ui, states: &[FrameState], current: usize) -> Option<usize> {
    let width = ui.available_width();
    let (rect, response) = ui.allocate_exact_size(egui::vec2(width, 28.0), egui::Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, "timeline"));
    if states.is_empty() {
        return None;
    }
    let cell = width / states.len() as f32;
    let painter = ui.painter();
    for (i, s) in states.iter().enumerate() {
        let x = rect.min.x + i as f32 * cell;
        let top = egui::Rect::from_min_size(egui::pos2(x, rect.min.y), egui::vec2(cell.max(1.0) - 0.5, 16.0));
        let bottom = egui::Rect::from_min_size(egui::pos2(x, rect.min.y + 17.0), egui::vec2(cell.max(1.0) - 0.5, 10.0));
        painter.rect_filled(top, 0.0, mask_colour(s.mask));
        painter.rect_filled(bottom, 0.0, pose_colour(s.pose));
    }
    let x = rect.min.x + (current as f32 + 0.5) * cell;
    painter.line_segment(
        [egui::pos2(x, rect.min.y), egui::pos2(x, rect.max.y)],
        egui::Stroke::new(2.0, egui::Color32::WHITE),
    );
    let pos = response.interact_pointer_pos()?;
    if response.clicked() || response.dragged() {
        return Some((((pos.x - rect.min.x) / cell).floor().max(0.0) as usize).min(states.len() - 1));
    }
    None
}

/// How many thumbnails the timeline shows: one per frame up to 16, else 16 evenly spread.
const THUMBNAILS: usize = 16;

/// The frames that get a thumbnail.
pub fn thumbnail_frames(frames: usize) -> Vec<usize> {
    if frames <= THUMBNAILS {
        return (0..frames).collect();
    }
    (0..THUMBNAILS).map(|i| i * (frames - 1) / (THUMBNAILS - 1)).collect()
}

/// Draws the thumbnail row (missing ones as grey boxes); returns the index of a clicked thumbnail.
pub fn thumbnails(ui: &mut egui::Ui, textures: &[Option<egui::TextureHandle>]) -> Option<usize> {
    let frames_total = textures.len();
    let mut clicked = None;
    let width = ui.available_width() / frames_total.max(1) as f32 - ui.spacing().item_spacing.x;
    let size = egui::vec2(width.max(8.0), width.max(8.0) * 0.75);
    ui.horizontal(|ui| {
        for (i, tex) in textures.iter().enumerate() {
            let (rect, response) = ui.allocate_exact_size(size, egui::Sense::click());
            match tex {
                Some(t) => {
                    let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
                    ui.painter().image(t.id(), rect, uv, egui::Color32::WHITE);
                }
                None => {
                    ui.painter().rect_filled(rect, 2.0, egui::Color32::from_gray(60));
                }
            }
            if response.clicked() {
                clicked = Some(i);
            }
        }
    });
    clicked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lost_frame_shows_lost_whatever_its_pose_and_a_held_one_only_with_a_pose() {
        assert_eq!(PoseState::of_result(true, true, false), PoseState::Lost);
        assert_eq!(PoseState::of_result(false, true, true), PoseState::Lost);
        assert_eq!(PoseState::of_result(true, false, true), PoseState::Held);
        assert_eq!(PoseState::of_result(false, false, true), PoseState::None);
        assert_eq!(PoseState::of_result(true, false, false), PoseState::Real);
    }
}
