//! The failure browser: `grasphoi view DIR` on a results folder (a batch's `--out`, or a folder
//! holding result folders) lists its results in the table of [`crate::table`] — sortable by any
//! shown column (worst first, then best first on a second click), filtered by an expression
//! ("CPP < 80", "any warning", "failed", [`Filter`]), each row with a thumbnail of its placed
//! hands and object rendered offscreen from the result's meshes. Up/Down walk the sorted list,
//! Enter (or a double click, or "open") opens the row's bundle in the editor, which runs its
//! stages and shows the metrics; a bar above the editor shows the row's metrics before → after,
//! Page Up/Down open the previous/next row, and Escape (or "< results") goes back to the list.
//!
//! The browser only holds the list; the editor ([`super::EditorApp`]) owns it and does the
//! opening (`EditorApp::open_browser_row`), so an opened row is an ordinary editor session.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::render::{Camera, CpuMesh, GpuMesh, Lighting, MeshDraw, OffscreenTarget, Orbit, RenderContext};
use crate::table::{self, Filter, Row, SHOWN};

/// Thumbnail size, pixels.
pub const THUMB_SIZE: [u32; 2] = [96, 72];

/// Thumbnails rendered per frame at most (the rest in the next frames).
const THUMBS_PER_FRAME: usize = 2;

/// What the browser asks the app to do.
#[derive(Clone, Debug, PartialEq)]
pub enum BrowserAction {
    /// Open this row (an index of [`Browser::rows`]) in the editor.
    Open(usize),
    /// Back to the list.
    Back,
}

/// The list of results and how it is shown.
pub struct Browser {
    dirs: Vec<PathBuf>,
    rows: Vec<Row>,
    /// Sorted by this column, worst first (`true`) or best first.
    sort: Option<(String, bool)>,
    pub filter_text: String,
    filter: Result<Filter, String>,
    /// Indices into `rows`, sorted and filtered.
    visible: Vec<usize>,
    /// The selected row (an index of `rows`).
    selected: Option<usize>,
    /// The row open in the editor.
    open: Option<usize>,
    /// Rendered thumbnails by row (`None`: it could not be rendered).
    thumbs: HashMap<usize, Option<egui::TextureHandle>>,
    /// The offscreen renderer, made at the first thumbnail (`Err`: none, with why).
    renderer: Option<Result<RenderContext, String>>,
}

impl std::fmt::Debug for Browser {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Browser")
            .field("dirs", &self.dirs)
            .field("rows", &self.rows.len())
            .finish_non_exhaustive()
    }
}

/// Whether `path` is a results folder the browser opens (a result folder or a folder of them)
/// rather than a bundle.
pub fn is_results_folder(path: &Path) -> bool {
    path.is_dir()
        && !path.join(crate::io::MANIFEST_FILE).exists()
        && table::result_folders(path).is_ok_and(|f| !f.is_empty())
}

impl Browser {
    /// The results under `dirs` (see [`table::read_rows`]), sorted by bundle.
    pub fn load(dirs: &[PathBuf]) -> Result<Self, table::TableError> {
        let mut rows = table::read_rows(dirs)?;
        table::sort_by_bundle(&mut rows);
        let mut b = Self {
            dirs: dirs.to_vec(),
            rows,
            sort: None,
            filter_text: String::new(),
            filter: Ok(Filter::All),
            visible: Vec::new(),
            selected: None,
            open: None,
            thumbs: HashMap::new(),
            renderer: None,
        };
        b.refresh();
        b.selected = b.visible.first().copied();
        Ok(b)
    }

    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// The rows shown, in order.
    pub fn visible_rows(&self) -> Vec<&Row> {
        self.visible.iter().map(|&i| &self.rows[i]).collect()
    }

    pub fn selected(&self) -> Option<&Row> {
        self.selected.map(|i| &self.rows[i])
    }

    /// The row open in the editor.
    pub fn open_row(&self) -> Option<&Row> {
        self.open.map(|i| &self.rows[i])
    }

    pub fn is_open(&self) -> bool {
        self.open.is_some()
    }

    pub fn sort(&self) -> Option<(&str, bool)> {
        self.sort.as_ref().map(|(c, w)| (c.as_str(), *w))
    }

    /// The filter's error, when the text does not parse or names an unknown column.
    pub fn filter_error(&self) -> Option<&str> {
        self.filter.as_ref().err().map(String::as_str)
    }

    pub fn thumbnail_count(&self) -> usize {
        self.thumbs.values().filter(|t| t.is_some()).count()
    }

    /// Sorts by `column`: worst first; the same column again flips the order.
    pub fn sort_by(&mut self, column: &str) {
        let worst_first = match &self.sort {
            Some((c, w)) if c == column => !w,
            _ => true,
        };
        self.sort = Some((column.to_owned(), worst_first));
        self.refresh();
    }

    pub fn set_filter(&mut self, text: &str) {
        text.clone_into(&mut self.filter_text);
        self.filter = Filter::parse(text).map_err(|e| e.to_string()).and_then(|f| {
            let unknown = f.unknown_columns(&table::columns(&self.rows));
            if unknown.is_empty() { Ok(f) } else { Err(format!("unknown column {}", unknown.join(", "))) }
        });
        self.refresh();
    }

    /// Moves the selection by `step` rows of the shown list.
    pub fn select_step(&mut self, step: isize) {
        if self.visible.is_empty() {
            return;
        }
        let at = self.selected.and_then(|s| self.visible.iter().position(|&i| i == s));
        let next = match at {
            None => 0,
            Some(k) => (k as isize + step).clamp(0, self.visible.len() as isize - 1) as usize,
        };
        self.selected = Some(self.visible[next]);
    }

    pub(crate) fn set_open(&mut self, row: Option<usize>) {
        self.open = row;
        if row.is_some() {
            self.selected = row;
        }
    }

    /// The row `step` places from the open one in the shown list.
    pub(crate) fn neighbour_of_open(&self, step: isize) -> Option<usize> {
        let k = self.visible.iter().position(|&i| Some(i) == self.open)? as isize + step;
        usize::try_from(k).ok().and_then(|k| self.visible.get(k).copied())
    }

    /// Re-sorts and re-filters; a selection the filter hides moves to the first shown row.
    fn refresh(&mut self) {
        let mut order: Vec<usize> = (0..self.rows.len()).collect();
        if let Some((column, worst_first)) = &self.sort {
            let mut sorted = self.rows.clone();
            if table::sort_worst_first(&mut sorted, column).is_ok() {
                // Back to indices by folder (one row per folder).
                let index: HashMap<&Path, usize> =
                    self.rows.iter().enumerate().map(|(i, r)| (r.folder.as_path(), i)).collect();
                order = sorted.iter().filter_map(|r| index.get(r.folder.as_path()).copied()).collect();
                if !worst_first {
                    order.reverse();
                }
            }
        }
        let filter = self.filter.as_ref().ok();
        self.visible = order.into_iter().filter(|&i| filter.is_none_or(|f| f.keeps(&self.rows[i]))).collect();
        if self.selected.is_none_or(|s| !self.visible.contains(&s)) {
            self.selected = self.visible.first().copied();
        }
    }

    /// Renders up to [`THUMBS_PER_FRAME`] missing thumbnails of shown rows.
    fn render_thumbnails(&mut self, ctx: &egui::Context) {
        let missing: Vec<usize> = self
            .visible
            .iter()
            .copied()
            .filter(|i| !self.thumbs.contains_key(i))
            .take(THUMBS_PER_FRAME)
            .collect();
        if missing.is_empty() {
            return;
        }
        let renderer =
            self.renderer.get_or_insert_with(|| RenderContext::new_headless().map_err(|e| e.to_string()));
        let Ok(render) = renderer else {
            for i in missing {
                self.thumbs.insert(i, None);
            }
            return;
        };
        for i in missing {
            let texture = thumbnail(render, &self.rows[i].folder).ok().map(|img| {
                let size = [img.width() as usize, img.height() as usize];
                let colour = egui::ColorImage::from_rgba_unmultiplied(size, img.as_raw());
                ctx.load_texture(format!("thumb {i}"), colour, egui::TextureOptions::LINEAR)
            });
            self.thumbs.insert(i, texture);
        }
        ctx.request_repaint();
    }
}

/// The placed hands and object of a result folder (`hand_*.obj`, `object.obj`, camera space)
/// from the camera's side, a little above, offscreen.
pub fn thumbnail(ctx: &RenderContext, folder: &Path) -> anyhow::Result<image::RgbaImage> {
    let load = |name: &str| -> Option<crate::geometry::TriMesh> {
        let path = folder.join(name);
        path.is_file()
            .then(|| crate::geometry::load_mesh(&path, crate::geometry::LoadOptions::default()).ok())?
    };
    let mut meshes = Vec::new();
    for (name, colour) in [
        ("hand_right.obj", [230, 150, 125, 255]),
        ("hand_left.obj", [230, 150, 125, 255]),
        ("object.obj", [80, 140, 205, 255]),
    ] {
        if let Some(m) = load(name) {
            meshes.push((m, colour));
        }
    }
    let bounds = meshes
        .iter()
        .filter_map(|(m, _)| m.aabb())
        .reduce(|a, b| a.union(&b))
        .ok_or_else(|| anyhow::anyhow!("{} holds no mesh", folder.display()))?;
    let [width, height] = THUMB_SIZE;
    // Camera space has +y down: the camera's own up is −y; yaw π looks from the camera's side.
    let orbit =
        Orbit { yaw: std::f32::consts::PI + 0.4, pitch: 0.3, up: glam::Vec3::NEG_Y, ..Orbit::default() };
    let camera = Camera::framing_aabb(&bounds, width, height, &orbit);
    let gpu: Vec<GpuMesh> = meshes
        .iter()
        .map(|(m, c)| GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(m, *c)))
        .collect::<Result<_, _>>()?;
    let draws: Vec<MeshDraw<'_>> = gpu.iter().map(MeshDraw::new).collect();
    let target = OffscreenTarget::new(ctx, width, height, crate::render::DEFAULT_CLEAR_COLOUR)?;
    target.render(ctx, ctx.offscreen_mesh_renderer(), &camera, &Lighting::default(), &draws)?;
    Ok(target.read_rgba(ctx)?)
}

/// A before → after cell in the editor's fonts (which have no arrow).
fn cell(row: &Row, before: &str, after: Option<&str>) -> String {
    table::shown_cell(row, before, after).replace('→', "->")
}

/// The sort columns of the list's headers: the `_after` column of a before → after pair.
fn sort_column(before: &'static str, after: Option<&'static str>) -> &'static str {
    after.unwrap_or(before)
}

/// Lays out the list (the whole window) and reads its keys; pushes what the app must do.
pub fn list_ui(b: &mut Browser, ui: &mut egui::Ui, actions: &mut Vec<BrowserAction>) {
    let ctx = ui.ctx().clone();
    b.render_thumbnails(&ctx);
    if !ctx.egui_wants_keyboard_input() {
        let pressed = |key: egui::Key| ctx.input(|i| i.modifiers.is_none() && i.key_pressed(key));
        if pressed(egui::Key::ArrowDown) {
            b.select_step(1);
        }
        if pressed(egui::Key::ArrowUp) {
            b.select_step(-1);
        }
        if pressed(egui::Key::Enter)
            && let Some(s) = b.selected
        {
            actions.push(BrowserAction::Open(s));
        }
    }
    egui::Panel::top("results header").show(ui, |ui| {
        ui.horizontal(|ui| {
            let dirs: Vec<String> = b.dirs.iter().map(|d| d.display().to_string()).collect();
            ui.strong(format!("results: {}", dirs.join(", ")));
            let failed = b.rows.iter().filter(|r| r.failed()).count();
            ui.label(format!("{} shown of {} ({failed} failed)", b.visible.len(), b.rows.len()));
        });
        ui.horizontal(|ui| {
            ui.label("filter:");
            let mut text = b.filter_text.clone();
            let edit = ui.add(
                egui::TextEdit::singleline(&mut text)
                    .hint_text("CPP < 80, any warning, failed, pd_mean_mm_after > 2 and ok")
                    .desired_width(360.0),
            );
            if edit.changed() {
                b.set_filter(&text);
            }
            if let Some(e) = b.filter_error() {
                ui.colored_label(ui.visuals().error_fg_color, e.to_owned());
            }
            if ui.button("open").on_hover_text("open the selected row in the editor (Enter)").clicked()
                && let Some(s) = b.selected
            {
                actions.push(BrowserAction::Open(s));
            }
        });
    });
    egui::CentralPanel::default().show(ui, |ui| {
        egui::ScrollArea::both().show(ui, |ui| {
            egui::Grid::new("results grid").striped(true).num_columns(3 + SHOWN.len()).show(ui, |ui| {
                ui.strong("");
                header(b, ui, "bundle", "bundle");
                header(b, ui, "status", "status");
                for (name, before, after) in SHOWN {
                    header(b, ui, name, sort_column(before, *after));
                }
                ui.end_row();
                let visible = b.visible.clone();
                for i in visible {
                    let row = &b.rows[i];
                    match b.thumbs.get(&i) {
                        Some(Some(t)) => {
                            ui.image((t.id(), egui::vec2(THUMB_SIZE[0] as f32, THUMB_SIZE[1] as f32)));
                        }
                        _ => {
                            ui.add_sized([THUMB_SIZE[0] as f32, THUMB_SIZE[1] as f32], egui::Label::new("–"));
                        }
                    }
                    let name = Path::new(row.text("bundle"))
                        .file_name()
                        .map_or_else(|| row.text("bundle").to_owned(), |n| n.to_string_lossy().into_owned());
                    let r =
                        ui.selectable_label(b.selected == Some(i), name).on_hover_text(row.text("bundle"));
                    if r.clicked() {
                        b.selected = Some(i);
                    }
                    if r.double_clicked() {
                        actions.push(BrowserAction::Open(i));
                    }
                    if row.failed() {
                        ui.colored_label(ui.visuals().error_fg_color, "failed")
                            .on_hover_text(row.text("error"));
                    } else {
                        ui.label("ok").on_hover_text(row.text("fallbacks"));
                    }
                    for (_, before, after) in SHOWN {
                        ui.label(cell(row, before, *after));
                    }
                    ui.end_row();
                }
            });
        });
    });
}

/// A sortable column header: a click sorts worst first, a second click best first.
fn header(b: &mut Browser, ui: &mut egui::Ui, name: &str, column: &str) {
    let arrow = match b.sort() {
        Some((c, true)) if c == column => " (worst first)",
        Some((c, false)) if c == column => " (best first)",
        _ => "",
    };
    if ui.button(format!("{name}{arrow}")).on_hover_text(format!("sort by {column}, worst first")).clicked() {
        b.sort_by(column);
    }
}

/// The bar above the editor while a row is open: back, the row, its metrics before → after.
pub fn open_bar(b: &Browser, ui: &mut egui::Ui, actions: &mut Vec<BrowserAction>) {
    let ctx = ui.ctx().clone();
    if !ctx.egui_wants_keyboard_input() {
        if ctx.input(|i| i.key_pressed(egui::Key::Escape)) {
            actions.push(BrowserAction::Back);
        }
        for (key, step) in [(egui::Key::PageDown, 1), (egui::Key::PageUp, -1)] {
            if ctx.input(|i| i.key_pressed(key))
                && let Some(next) = b.neighbour_of_open(step)
            {
                actions.push(BrowserAction::Open(next));
            }
        }
    }
    let Some(row) = b.open_row() else { return };
    egui::Panel::top("results row").show(ui, |ui| {
        ui.horizontal_wrapped(|ui| {
            if ui.button("< results").on_hover_text("back to the list (Escape)").clicked() {
                actions.push(BrowserAction::Back);
            }
            ui.strong(row.text("bundle"));
            if row.failed() {
                ui.colored_label(ui.visuals().error_fg_color, format!("failed: {}", row.text("error")));
            }
            for (name, before, after) in SHOWN {
                ui.label(format!("{name} {}", cell(row, before, *after)));
            }
            ui.label("(Page Up/Down: previous/next result)");
        });
    });
}
