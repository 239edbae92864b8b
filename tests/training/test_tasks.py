import pytest
from bag_dynamics_training.errors import DatasetError
from bag_dynamics_training.tasks import TASKS, Action, Controlled, Handle, parse_file_name, task


def test_table_one():
    assert len(TASKS) == 20
    assert [t.index for t in TASKS.values() if t.stiff] == list(range(11, 21))
    assert task(1).action == task(11).action == Action.PUSHING
    assert task(1).controlled == Controlled.SPHERE_EFFECTOR
    assert task(6).right == Handle.RELEASED and not task(6).sphere_inside
    assert task(19).action == Action.LIFTING and task(19).controlled == Controlled.LEFT_HANDLE
    for row in range(1, 11):
        soft, stiff = task(row), task(row + 10)
        assert (soft.sphere_inside, soft.left, soft.right, soft.action) == (
            stiff.sphere_inside,
            stiff.left,
            stiff.right,
            stiff.action,
        )


@pytest.mark.parametrize(
    ("name", "index", "split"),
    [
        ("s1_soft_ballin_f_f_ballmove_train.h5", 1, "train"),
        ("s3_soft_ballin_circle_f_ballnomove_noeffector_test.h5", 3, "test"),
        ("s10_soft_noballin_lift_r_ballnomove_noeffector_valid.h5", 10, "valid"),
        ("s18_stiff_noballin_open_f_ballnomove_noeffector_train.h5", 18, "train"),
    ],
)
def test_published_file_names(name, index, split):
    found, found_split = parse_file_name(name)
    assert (found.index, found_split) == (index, split)
    assert found.file_name(split) == name


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("s3_stiff_ballin_circle_f_ballnomove_noeffector_test.h5", "is s3_soft_ballin"),
        ("s21_soft_ballin_f_f_ballmove_train.h5", "tasks are 1 to 20"),
        ("bag.h5", "not a task file name"),
    ],
)
def test_inconsistent_names_are_refused(name, message):
    with pytest.raises(DatasetError, match=message):
        parse_file_name(name)
