"""One test per dataset check (``pipeline.core.checks.checks.CHECKS``); each failure lists every violation."""

from pipeline.core.checks import checks


def _assert_clean(violations):
    assert not violations, f"{len(violations)} violations:\n" + "\n".join(violations)


def test_files_present(dataset_view):
    _assert_clean(checks.check_files(dataset_view))


def test_split_files_load_and_match_records(dataset_view):
    _assert_clean(checks.check_split_files(dataset_view))


def test_masks_decode_at_image_size(dataset_view):
    _assert_clean(checks.check_masks_decode(dataset_view))


def test_visible_inside_amodal(dataset_view):
    _assert_clean(checks.check_visible_inside_amodal(dataset_view))


def test_occluded_is_amodal_minus_visible(dataset_view):
    _assert_clean(checks.check_occluded_is_difference(dataset_view))


def test_area_and_bbox_match_masks(dataset_view):
    _assert_clean(checks.check_area_bbox(dataset_view))


def test_occlusion_rates_consistent(dataset_view):
    _assert_clean(checks.check_occlusion_rate(dataset_view))


def test_ids_unique_across_splits(dataset_view):
    _assert_clean(checks.check_unique_ids(dataset_view))


def test_no_object_model_in_two_splits(dataset_view):
    _assert_clean(checks.check_disjoint_models(dataset_view))


def test_no_shape_in_two_splits(dataset_view):
    _assert_clean(checks.check_disjoint_geometry(dataset_view))


def test_order_is_a_permutation(dataset_view):
    _assert_clean(checks.check_order(dataset_view))


def test_occluded_by_references_exist(dataset_view):
    _assert_clean(checks.check_occluded_by(dataset_view))


def test_split_files_and_records_have_the_coco_shape(dataset_view):
    _assert_clean(checks.check_shapes(dataset_view))


def test_files_have_the_bytes_that_were_written(dataset_view):
    _assert_clean(checks.check_file_hashes(dataset_view))


def test_records_hold_what_the_run_wrote(dataset_view):
    _assert_clean(checks.check_record_hashes(dataset_view))


def test_every_number_is_finite_and_in_range(dataset_view):
    _assert_clean(checks.check_numbers(dataset_view))


def test_every_image_and_depth_file_decodes(dataset_view):
    _assert_clean(checks.check_images_decode(dataset_view))


def test_annotations_hold_only_the_keys_the_writer_writes(dataset_view):
    _assert_clean(checks.check_annotation_keys(dataset_view))


def test_camera_matrices_and_rotations_are_what_they_claim(dataset_view):
    _assert_clean(checks.check_geometry(dataset_view))


def test_meshes_drawn_with_their_poses_cover_their_amodal_masks(dataset_view):
    _assert_clean(checks.check_reprojection(dataset_view))


def test_depth_sensor_images_are_plausible_where_the_preset_has_a_sensor(dataset_view):
    # This dataset's sensor is ideal (no depth_sensor/): the check holds it to naming none;
    # tests/test_depth_sensor_output.py runs it on a ToF dataset and on damaged ones.
    _assert_clean(checks.check_depth_sensor(dataset_view))


def test_a_targeted_dataset_has_the_calibration_its_config_toml_says(dataset_view):
    _assert_clean(checks.check_occlusion_calibration(dataset_view))


def test_every_check_has_a_test():
    tested = {"occlusion_calibration", "depth_sensor", "annotation_keys", "geometry", "reprojection", "shapes", "file_hashes", "record_hashes", "numbers",
              "images_decode", "files", "split_files", "masks_decode", "visible_inside_amodal",
              "occluded_is_difference", "area_bbox", "occlusion_rate", "unique_ids", "disjoint_models",
              "disjoint_geometry", "order", "occluded_by"}
    assert set(checks.CHECKS) == tested, f"checks without a test here: {sorted(set(checks.CHECKS) - tested)}"
