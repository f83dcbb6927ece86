"""The bad-input corpus: each case is a command line over a file from ``make_corpus.py`` and the keywords
its one ``error:`` line must hold (the problem and the fix). ``{c}`` is the corpus folder, ``{out}`` an
output folder that must stay absent.

Decisions on clouds that could be scored with a warning instead:
- only a plane (a bare floor), only walls, a single point, all points one point: refused. Scoring them gives
  an empty ranking that looks like "nothing can fall"; a user needs to hear that the scan holds no objects.
- upside down (z flipped): not in the corpus. Perception guesses the frame and finds the floor and the
  object of the flipped room, so it is scored as usual (a user gets the right answer); it is no bad input.
- only walls: the frame guess may take a wall for the floor; perception then finds no objects, and score
  refuses a scan (or a scene JSON) without objects instead of writing an empty report.
- in km, or with huge coordinates: refused by the extent check, naming the unit fix.
"""

CASES = [
    # id, command line (split at spaces before {c}/{out} are filled in), keywords
    # -- scene JSON (score, sensitivity, validate read them with one loader)
    ("json-empty", "score {c}/empty.json --out {out}", ["empty (0 bytes)", "give a scene"]),
    ("json-syntax", "score {c}/syntax.json --out {out}", ["not valid JSON", "line 1"]),
    ("json-list", "score {c}/list.json --out {out}", ["JSON object", "objects"]),
    ("json-no-objects", "score {c}/no_objects.json --out {out}", ["no objects", "add the objects"]),
    ("json-bad-shape", "score {c}/bad_shape.json --out {out}", ["pyramid", "box", "cylinder"]),
    ("json-neg-radius", "score {c}/neg_radius.json --out {out}", ["radius", "> 0"]),
    ("json-no-support", "score {c}/no_support.json --out {out}", ["shelf", "table"]),
    ("json-off-support", "score {c}/off_support.json --out {out}", ["does not touch its support 'table'",
                                                                    "offset from the support's centre"]),
    ("json-nan-height", "score {c}/nan_height.json --out {out}", ["height", "number"]),
    ('json-dup-names', 'score {c}/dup_names.json --out {out}', ["'mug'", 'unique']),
    ("json-zero-objects", "score {c}/zero_objects.json --out {out}", ["no objects", "add the objects"]),
    ("sens-json-bad-shape", "sensitivity {c}/bad_shape.json --out {out}", ["pyramid", "box"]),
    ("validate-json-syntax", "validate {c}/syntax.json --field wind --out {out}", ["not valid JSON"]),
    # -- clouds
    ("ply-truncated", "score {c}/truncated.ply --out {out}", ["truncated.ply", "1000", "re-export"]),
    ("ply-count-short", "score {c}/count_short.ply --out {out}", ["100", "fewer", "re-export"]),
    ("cloud-over-budget", "score {c}/room.ply --out {out} --set input.max_points=1000",
     ["exceed input.max_points = 1,000", "downsample", "crop"]),
    ("ply-garbage", "score {c}/not_ply.ply --out {out}", ["not a valid PLY", "re-export"]),
    ("ply-empty", "score {c}/empty.ply --out {out}", ["empty (0 bytes)", "give"]),
    ("pcd-truncated", "score {c}/truncated.pcd --out {out}", ["500", "re-export"]),
    ("pcd-no-xyz", "score {c}/no_xyz.pcd --out {out}", ["x y z", "re-export"]),
    ("ply-ascii-word", "score {c}/word.ply --out {out}", ["corrupt PLY", "'x' is not a number",
                                                          "re-export"]),
    ("pcd-ascii-word", "score {c}/word.pcd --out {out}", ["corrupt PCD", "'two' is not a number",
                                                          "re-export"]),
    ("xyz-words", "score {c}/words.xyz --out {out}", ["not numbers", "x y z"]),
    ("xyz-two-cols", "score {c}/two_cols.xyz --out {out}", ["fewer than 3", "x y z"]),
    ("npy-shape", "score {c}/shape.npy --out {out}", ["(10, 4, 2)", "[N,3]"]),
    ("cloud-plane", "score {c}/plane.npy --out {out}", ["single flat plane", "scan the furniture"]),
    ("cloud-walls", "score {c}/walls.npy --out {out}", ["no objects", "scan"]),
    ("cloud-km", "score {c}/km.npy --out {out}", ["too small", "kilometres"]),
    ("cloud-duplicated", "score {c}/duplicated.npy --out {out}", ["all the same point", "give a scan"]),
    ("cloud-single", "score {c}/single.npy --out {out}", ["is 1 point", "give a scan"]),
    ("cloud-huge", "score {c}/huge.npy --out {out}", ["implausible", "m or mm"]),
    ("sens-cloud-km", "sensitivity {c}/km.npy --out {out}", ["too small", "kilometres"]),
    # -- RGB-D folders
    ("rgbd-8bit", "score {c}/rgbd_8bit --out {out}", ["8-bit", "16-bit", "depth_scale"]),
    ("rgbd-no-intrinsics", "score {c}/rgbd_no_intr --out {out}", ["no intrinsics.json", "fx"]),
    ("rgbd-bad-keys", "score {c}/rgbd_bad_keys --out {out}", ["fx, fy, cx, cy", "fix the file"]),
    ('rgbd-bad-json', 'score {c}/rgbd_bad_intr_json --out {out}',
     ['intrinsics.json', 'fx, fy, cx, cy', 'fix the file']),
    ("rgbd-size", "score {c}/rgbd_size --out {out}", ["32x24", "64x48", "same size"]),
    ("rgbd-zero", "score {c}/rgbd_zero --out {out}", ["no valid depth", "give"]),
    # -- --config TOML and --set, on every command that takes them
    ('config-missing', 'score {c}/good.json --out {out} --config {c}/nope.toml',
     ['no such file', 'check the path']),
    ("config-syntax", "demo --out {out} --config {c}/syntax.toml", ["not valid TOML", "line"]),
    ('config-unknown-key', 'score {c}/good.json --out {out} --config {c}/unknown_key.toml',
     ['speed_mph', 'speed_ms']),
    ("config-unknown-section", "demo --out {out} --config {c}/unknown_section.toml", ["weather", "wind"]),
    ('config-wrong-type', 'score {c}/good.json --out {out} --config {c}/wrong_type.toml',
     ['speed_ms', 'fast', 'number']),
    ('demo-unknown-field', 'demo --out {out} --field lava', ["unknown field 'lava'"]),
    ("set-no-equals", "demo --out {out} --set wind.speed_ms", ["key=value"]),
    ("set-unknown-key", "score {c}/good.json --out {out} --set wind.speed_mph=3", ["speed_mph", "speed_ms"]),
    ("set-bad-value", "score {c}/good.json --out {out} --set wind.speed_ms=fast", ["fast", "number"]),
    ("sens-set-unknown", "sensitivity {c}/good.json --out {out} --set nosuch.key=1", ["nosuch"]),
    ('validate-config-syntax', 'validate {c}/good.json --field wind --out {out} --config {c}/syntax.toml',
     ['not valid TOML']),
    ("fit-config-unknown", "fit {c}/fit/unknown_scene.csv --scenes {c}/fit --out {out}/p.json "
                           "--config {c}/unknown_key.toml",
     ['speed_mph']),
    # -- fit: rankings / choices / judgments
    ("fit-empty", "fit {c}/fit/empty.csv --scenes {c}/fit --out {out}/p.json", ["empty", "header"]),
    ('fit-header-only', 'fit {c}/fit/header_only.csv --scenes {c}/fit --out {out}/p.json',
     ['no data rows', 'add']),
    ("fit-unknown-scene", "fit {c}/fit/unknown_scene.csv --scenes {c}/fit --out {out}/p.json", ["s9", "s0"]),
    ('fit-unknown-object', 'fit {c}/fit/unknown_object.csv --scenes {c}/fit --out {out}/p.json',
     ['vase', 'mug']),
    ('fit-bad-columns', 'fit {c}/fit/bad_columns.csv --scenes {c}/fit --out {out}/p.json',
     ['where,what', 'judgments', 'fix the header']),
    ('fit-one-object', 'fit {c}/fit/one_object.csv --scenes {c}/fit --out {out}/p.json',
     ['only 1 object', 'at least 2']),
    ("fit-ties", "fit {c}/fit/ties.csv --scenes {c}/fit --out {out}/p.json", ["tie", "strict"]),
    ("fit-twice", "fit {c}/fit/twice.csv --scenes {c}/fit --out {out}/p.json", ["mug", "more than once"]),
    ('fit-pair-tie', 'fit {c}/fit/pair_tie.csv --scenes {c}/fit --out {out}/p.json',
     ['no winner', 'ties are not allowed']),
    ('fit-p-out', 'fit {c}/fit/p_out.csv --scenes {c}/fit --out {out}/p.json',
     ['1.7', '[0, 1]', 'share of raters']),
    # -- params.json (score, demo, sensitivity)
    ('params-missing', 'score {c}/good.json --out {out} --params {c}/nope.json',
     ['no such file', 'fallrisk fit']),
    ("params-syntax", "demo --out {out} --params {c}/params_syntax.json", ["not valid JSON"]),
    ('params-unknown', 'score {c}/good.json --out {out} --params {c}/params_unknown.json',
     ['gravity_on_mars', 'known']),
    ('params-bounds', 'sensitivity {c}/good.json --out {out} --params {c}/params_bounds.json',
     ['friction_scale', '-5']),
    ("params-list", "score {c}/good.json --out {out} --params {c}/params_list.json", ["fallrisk fit"]),
    # -- validate --truth
    ('truth-missing', 'validate {c}/good.json --field wind --out {out} --truth {c}/nope.json',
     ['no such file']),
    ('truth-no-fields', 'validate {c}/good.json --field wind --out {out} --truth {c}/truth_no_fields.json',
     ["'fields'", 'oracle']),
    ("truth-unknown-field", "validate {c}/good.json --field earthquake --out {out} "
                            "--truth {c}/truth_wind_only.json",
     ['earthquake', 'wind']),
    # -- validate: several scenes, --calibration
    ("validate-two-scenes", "validate {c}/good.json {c}/good.json --field wind --out {out}",
     ["one scene", "--calibration"]),
    ("calib-bins", "validate --calibration {c}/good.json --field wind --out {out} --bins 0",
     ["--bins", ">= 1"]),
    ("calib-binning", "validate --calibration {c}/good.json --field wind --out {out} --binning kmeans",
     ["invalid choice", "kmeans"]),
    ("calib-no-scenes", "validate --calibration {c}/physion_empty --field wind --out {out}",
     ["without scene JSONs", "give the scene files"]),
    ("calib-truth-folder", "validate --calibration {c}/good.json --field wind --out {out} --truth {c}/fit",
     ["no truth file good.json", "named like the scene files"]),
    ("calib-one-truth-file", "validate --calibration {c}/good.json {c}/good.json --field wind --out {out} "
                             "--truth {c}/truth_wind_only.json", ["one truth file for 2 scenes", "folder"]),
    ("calib-truth-auto", "validate --calibration {c}/good.json --field wind --out {out} --truth auto",
     ["--truth auto", "no truth file", "--truth DIR"]),
    ("calib-truth-objects", "validate --calibration {c}/good.json --field wind --out {out} "
                            "--truth {c}/truth_other_objects.json", ["no object 'mug'", "drop --truth"]),
    # -- mocap
    ("mocap-missing", "mocap {c}/nope.trc", ["no such file", "check the path"]),
    ("mocap-empty-trc", "mocap {c}/empty.trc", ["not a TRC file", "export"]),
    ('mocap-wrong-ext', 'mocap {c}/walk.mp4', ["'.mp4'", '.c3d']),
    ("mocap-empty-npz", "mocap {c}/no_markers.npz", ["npz", "numpy.savez"]),
    ("mocap-npz-no-positions", "mocap {c}/no_positions.npz", ["positions", "numpy.savez"]),
    ("mocap-npz-no-rate", "mocap {c}/no_rate.npz", ["rate_hz", "numpy.savez"]),
    ("mocap-no-markers", "mocap {c}/no_markers.trc", ["marker"]),
    ("mocap-empty-bvh", "mocap {c}/empty.bvh", ["not a BVH file", "export"]),
    ("mocap-bad-units", "mocap {c}/walk.npz --units furlong", ["furlong", "mm, cm or m"]),
    ('mocap-bad-up', 'mocap {c}/walk.npz --up w', ["'w'", 'x, y or z']),
    ("mocap-garbage-bvh", "mocap {c}/cut.bvh", ["cut.bvh", "re-export"]),
    # -- physion
    ("physion-missing", "physion {c}/nope --out {out}", ["not a folder", "physion_towers"]),
    ("physion-no-human", "physion {c}/physion_nohuman --out {out}", ["human_by_stim.csv"]),
    ("physion-no-columns", "physion {c}/physion_nocols --out {out}", ["stim_name", "column"]),
    ("physion-no-rows", "physion {c}/physion_empty --out {out}", ["no rows", "physion_towers"]),
    # -- inputs
    ("score-missing", "score {c}/nope.ply --out {out}", ["no such file", "check the path"]),
    ("score-unknown-ext", "score {c}/walk.mp4 --out {out}", ["unknown input type", "PLY"]),
    ("score-empty-folder", "score {c}/physion_nohuman --out {out}", ["holds no scene", "give"]),
]
