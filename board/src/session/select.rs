//! How `--materials auto` reports its choice: the lines printed and
//! `materials-selection.json` (every candidate K's held-out score and energy, the rule, the
//! chosen K). The choice itself is the core's [`spherefit::fit::Fitter::select_materials`].

use spherefit::fit::Selection;

/// The lines `--materials auto` prints: each K's pooled held-out score and largest
/// `ρd + ρs`, then the choice and the rule behind it.
pub fn describe_selection(sel: &Selection) -> String {
    let energy_max = sel.options.energy_max;
    let mut s = String::new();
    for k in &sel.scores {
        if !k.tried {
            s += &format!(
                "materials auto: K={} not tried (the previous K did not improve the choice)\n",
                k.materials
            );
            continue;
        }
        let h = k
            .holdout_relative_rmse
            .map_or("-".to_string(), |h| format!("{h:.4}"));
        s += &format!(
            "materials auto: K={} held-out relative RMSE {h} ({} of {} folds), max rho_d+rho_s {:.3}{}\n",
            k.materials,
            k.folds_fitted,
            sel.options.folds,
            k.max_energy,
            if k.feasible {
                String::new()
            } else {
                format!(" > {energy_max}: rejected (energy bound)")
            }
        );
    }
    s += &format!(
        "materials auto: chose K={} (a larger K must lower the held-out score by more than {}%)\n",
        sel.chosen,
        100.0 * sel.options.margin
    );
    s
}

/// The selection as JSON (`materials-selection.json`).
pub fn selection_json(sel: &Selection) -> serde_json::Value {
    let energy_max = sel.options.energy_max;
    serde_json::json!({
        "chosen": sel.chosen,
        "rule": format!(
            "held-out-light relative RMSE pooled over {f} folds (light l in fold l mod {f}), \
             each fold fitted as the delivered fit; a larger K must lower it by more than \
             {m}% and keep rho_d + rho_s <= {energy_max} per channel{g}",
            f = sel.options.folds,
            m = 100.0 * sel.options.margin,
            g = if sel.options.greedy {
                "; the sweep stops at the first K that does not replace the choice"
            } else {
                ""
            },
        ),
        "candidates": sel.scores.iter().map(|k| serde_json::json!({
            "materials": k.materials,
            "tried": k.tried,
            "folds_fitted": k.folds_fitted,
            "holdout_relative_rmse": k.holdout_relative_rmse,
            "max_energy": k.max_energy,
            "feasible": k.feasible,
        })).collect::<Vec<_>>(),
    })
}
