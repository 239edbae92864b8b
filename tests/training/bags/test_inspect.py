from bag_dynamics_training.bags.convert import convert_task_file
from bag_dynamics_training.cli import main


def test_inspect_reports_tasks_splits_and_topics(generated_file, published_file, tmp_path, capsys):
    out = tmp_path / "bags"
    convert_task_file(generated_file[0], out, progress=False)
    convert_task_file(published_file[0], out, progress=False)
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "task s1_soft_ballin_f_f_ballmove, split train, source generated" in text
    assert "task s3_soft_ballin_circle_f_ballnomove_noeffector, split test, source published" in text
    assert "source file frame: unity" in text
    assert "4 episodes, 40 frames" in text and "3 episodes, 36 frames" in text
    assert "/bag_dynamics/keypoints" in text and "bag_dynamics_msgs/msg/Episode" in text
    assert "2 bags, 2 tasks; episodes per split: test 3, train 4" in text


def test_cli_reports_data_errors_in_one_line(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.strip() == f"bagdyn inspect: {tmp_path / 'missing'}: no such bag folder"
