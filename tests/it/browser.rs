//! The failure browser (`grasphoi view RESULTS_DIR`) driven through egui_kittest: sorting by a
//! column header, the filter, thumbnails rendered offscreen, Up/Down, opening a row in the
//! editor and going back to the list.

use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable as _;
use grasphoi::app::{EditorApp, Startup};

/// A batch over four of the batch tests' bundles and their broken one.
fn results() -> &'static PathBuf {
    static R: OnceLock<PathBuf> = OnceLock::new();
    R.get_or_init(|| {
        let b = crate::batch::bundles();
        let out = b.root.join("browser");
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_grasphoi"))
            .arg("batch")
            .args(&b.good[..4])
            .arg(&b.broken)
            .arg("--out")
            .arg(&out)
            .arg("--json")
            .output()
            .unwrap()
            .status;
        assert_eq!(status.code(), Some(1), "one bundle fails");
        out
    })
}

fn harness() -> Harness<'static, EditorApp> {
    let dir = results().clone();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1100.0, 640.0))
        .wgpu()
        .build_eframe(move |cc| EditorApp::new(cc, Startup::Results(vec![dir])));
    h.run();
    h
}

fn shown(h: &Harness<'static, EditorApp>) -> Vec<String> {
    h.state().browser().unwrap().visible_rows().iter().map(|r| r.text("bundle").to_owned()).collect()
}

fn cpp(h: &Harness<'static, EditorApp>) -> Vec<Option<f64>> {
    h.state().browser().unwrap().visible_rows().iter().map(|r| r.number("cpp_percent_after")).collect()
}

#[test]
fn the_browser_sorts_filters_walks_and_opens_rows() {
    let mut h = harness();
    assert!(grasphoi::app::browser::is_results_folder(results()));
    let all = shown(&h);
    assert_eq!(all.len(), 5, "{all:?}");
    let mut sorted = all.clone();
    sorted.sort();
    assert_eq!(all, sorted, "by bundle at first");
    // Thumbnails come a few per frame, from the result's meshes.
    for _ in 0..6 {
        h.step();
    }
    assert!(h.state().browser().unwrap().thumbnail_count() >= 3, "thumbnails rendered offscreen");

    // The README's picture of the list (written only when snapshots are updated).
    if std::env::var("UPDATE_SNAPSHOTS").is_ok_and(|v| matches!(v.trim(), "1" | "true" | "yes")) {
        h.run();
        let image = h.render().expect("render the browser");
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("screenshots/results_browser.png");
        image.save(&path).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    }

    // Sort by CPP: failed first, then the lowest CPP; a second click reverses.
    h.get_by_label_contains("CPP %").click();
    h.run();
    let c = cpp(&h);
    assert_eq!(c[0], None, "the failed row first");
    let values: Vec<f64> = c[1..].iter().map(|x| x.unwrap()).collect();
    assert!(values.windows(2).all(|w| w[0] <= w[1]), "worst (lowest) CPP first: {values:?}");
    h.get_by_label_contains("CPP %").click();
    h.run();
    let reversed: Vec<f64> = cpp(&h).into_iter().flatten().collect();
    assert!(reversed.windows(2).all(|w| w[0] >= w[1]), "best first: {reversed:?}");
    assert_eq!(cpp(&h).last(), Some(&None));

    // Filter: a threshold between the results keeps exactly the rows below it.
    let mid = 0.5 * (values[0] + values[values.len() - 1]);
    let expected = values.iter().filter(|&&x| x < mid).count();
    h.state_mut().browser_mut().unwrap().set_filter(&format!("CPP < {mid}"));
    h.run();
    assert_eq!(shown(&h).len(), expected);
    assert!(cpp(&h).iter().all(|x| x.is_some_and(|x| x < mid)));
    h.state_mut().browser_mut().unwrap().set_filter("failed");
    h.run();
    assert_eq!(shown(&h).len(), 1);
    h.state_mut().browser_mut().unwrap().set_filter("cpx < 3");
    h.run();
    assert!(h.state().browser().unwrap().filter_error().is_some_and(|e| e.contains("cpx")));
    h.state_mut().browser_mut().unwrap().set_filter("ok");
    h.run();
    assert_eq!(shown(&h).len(), 4);

    // Up/Down walk the sorted list; Enter opens the selected row.
    let order = shown(&h);
    let selected = |h: &Harness<'static, EditorApp>| {
        h.state().browser().unwrap().selected().unwrap().text("bundle").to_owned()
    };
    assert_eq!(selected(&h), order[0]);
    h.key_press(egui::Key::ArrowDown);
    h.key_press(egui::Key::ArrowDown);
    h.run();
    assert_eq!(selected(&h), order[2]);
    h.key_press(egui::Key::ArrowUp);
    h.run();
    assert_eq!(selected(&h), order[1]);
    h.key_press(egui::Key::Enter);
    // The editor's spinner turns while the stages run: steps, not `run`.
    h.step();
    h.step();
    let app = h.state();
    assert!(app.browser().unwrap().is_open());
    let root = app.scene().expect("the row's bundle is open").bundle.root.clone();
    assert_eq!(root, PathBuf::from(&order[1]));
    // The editor runs its stages; the bar shows the row's metrics before → after.
    let deadline = Instant::now() + Duration::from_secs(240);
    while h.state().is_busy() {
        assert!(Instant::now() < deadline, "the opened row's stages did not finish");
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    h.run();
    assert!(h.state().run().metrics.is_some(), "the stages ran through metrics");
    h.get_by_label("< results");
    // The editor's own run of the bundle gives the metrics the batch wrote for the row.
    let m = h.state().run().metrics.clone().unwrap();
    let short = grasphoi::table::short;
    h.get_by_label(&format!("CPP % {} -> {}", short(m.before.cpp_percent), short(m.after.cpp_percent)));

    // Back to the list, sort and filter kept.
    h.get_by_label("< results").click();
    h.run();
    assert!(!h.state().browser().unwrap().is_open());
    assert_eq!(shown(&h), order);
    h.get_by_label_contains("CPP %").click();
    h.run();
    // Escape from an opened row goes back too.
    h.key_press(egui::Key::Enter);
    h.step();
    h.step();
    assert!(h.state().browser().unwrap().is_open());
    h.key_press(egui::Key::Escape);
    h.step();
    h.step();
    assert!(!h.state().browser().unwrap().is_open());
}
