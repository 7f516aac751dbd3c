"""Faults of the surroundings (issue 24), fault x command: what happens, what is lost, and the tests that assert it.

`scripts/faults_table.py` renders this list into docs/reliability.md and checks that every test named here
exists, so the table cannot claim a behaviour no test asserts. A test marked `(slow)` runs with `-m slow`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Fault:
    fault: str
    command: str
    happens: str
    lost: str
    tests: tuple[str, ...]  # "tests/file.py::test_name"; "(slow)" after a name: marked slow


FAULTS = [
    Fault("MCAP log with no footer (the recorder crashed, the robot lost power)", "`ingest --watch`",
          "waits while the file grows; once unchanged for `--crashed-after` s (default 180) it is salvaged: every "
          "complete message is read and the manifest lists the log under `salvaged`",
          "the messages after the damage",
          ("tests/test_watch.py::test_a_crashed_recording_is_salvaged_once_it_stops_growing",)),
    Fault("MCAP log with no footer", "`ingest`",
          "reads up to the damage; the summary counts it as \"read up to the damage\", not as skipped",
          "the messages after the damage",
          ("tests/test_bad_input_fixes.py::test_ingest_says_a_truncated_mcap_is_damaged",)),
    Fault("ROS 2 bag without `metadata.yaml`", "`ingest --watch`",
          "waits for `--crashed-after`, then reads the `.db3` directly (topics and types from its own tables); "
          "listed under `salvaged`",
          "nothing that was committed",
          ("tests/test_watch.py::test_a_ros2_bag_without_metadata_is_read_from_its_db3_once_stale",)),
    Fault("ROS 2 bag whose recorder died with a `-wal` beside the `.db3`", "`ingest --watch`",
          "the committed messages, those only in the write-ahead log included (replayed in a temporary copy; "
          "the input's files are not touched)",
          "rows of the unfinished transaction",
          ("tests/test_watch.py::test_a_ros2_bag_with_a_write_ahead_log_gets_its_committed_messages",)),
    Fault("ROS 2 bag whose `.db3` is still locked for writing", "`ingest --watch`",
          "waits (the reason says \"locked\") until unchanged for `--crashed-after`; a finished bag is taken "
          "after the settle time",
          "nothing",
          ("tests/test_watch.py::test_a_ros2_bag_whose_db3_is_locked_for_writing_waits",
           "tests/test_watch.py::test_a_finished_ros2_bag_is_taken_after_the_settle_time")),
    Fault("a data worker blocked in a decoder or a read", "`train`, `data.num_workers` > 0",
          "after `data.worker_timeout` s (default 600) one line names the worker and the input it last opened; "
          "the stalled worker is killed, the run exits 2 keeping its checkpoints, and the same command resumes "
          "exactly",
          "the steps since the last checkpoint (redone on resume)",
          ("tests/test_stalls.py::test_a_worker_blocked_in_a_decoder_is_named_with_its_input_and_killed",
           "tests/test_stalls.py::test_train_stops_with_exit_2_naming_a_stalled_worker (slow)",
           "tests/test_stalls.py::test_a_stalled_run_resumes_exactly_once_the_store_answers (slow)")),
    Fault("an object store that accepts the connection and never answers", "every reader (`train`, `ingest`, ...)",
          "each request ends after `data.storage.timeout_s` (60) and `data.storage.retries` (2) more tries; one "
          "line names the URL, the object is skipped and counted, the other inputs flow; with "
          "`data.num_workers=0` too",
          "that object",
          ("tests/test_stalls.py::test_a_read_from_a_server_that_never_answers_fails_in_bounded_time_naming_the_url",
           "tests/test_stalls.py::test_a_dead_url_beside_a_good_video_is_skipped_counted_and_the_video_still_gives_clips",
           "tests/test_stalls.py::test_train_skips_and_counts_an_object_whose_reads_stall")),
    Fault("a FIFO, socket or device among the inputs", "`train`, `ingest`",
          "left out when the inputs are scanned, with one line (a FIFO `.mcap` used to hang both, past SIGTERM)",
          "nothing",
          ("tests/test_stalls.py::test_a_fifo_among_the_inputs_is_skipped_with_one_line",
           "tests/test_stalls.py::test_train_and_ingest_end_with_a_fifo_among_the_inputs")),
    Fault("a rank SIGKILLed mid-run", "`torchrun --max-restarts=1 ... train`, 2 gloo ranks",
          "the agent restarts the group, which resumes from the last checkpoint; losses, metrics rows and export "
          "tensors equal an uninterrupted run (`data.num_workers` 0 and 2)",
          "the steps since the last checkpoint (redone)",
          ("tests/test_elastic.py::test_a_rank_killed_mid_run_is_restarted_and_ends_as_uninterrupted (slow)",
           "tests/test_elastic.py::test_kill_point_fires_only_on_the_named_rank_and_first_attempt")),
    Fault("SIGTERM to every process at once (SLURM preemption)", "`torchrun ... train`",
          "one checkpoint, a clean exit; the next start resumes and ends as an uninterrupted run",
          "nothing",
          ("tests/test_elastic.py::test_sigterm_to_every_process_saves_one_checkpoint_and_the_next_start_resumes (slow)",)),
    Fault("SIGUSR2 from submitit's requeue handler", "`train` under the submitit launcher",
          "the run saves first, then hands the signal to the handler that requeues it",
          "nothing",
          ("tests/test_elastic.py::test_stop_takes_usr2_over_only_from_an_installed_handler_and_hands_it_back",
           "tests/test_elastic.py::test_usr2_under_a_requeue_handler_saves_first_then_hands_over (slow)")),
    Fault("a checkpoint write that fails (disk full, a file-size limit)", "`train`",
          "one line naming `state.pt` and the error, exit 2; the previous checkpoint stays complete and loadable; "
          "no temporary file",
          "the steps since the previous checkpoint",
          ("tests/test_write_faults.py::test_a_checkpoint_write_that_fails_is_one_line_and_keeps_the_previous_one",
           "tests/test_write_faults.py::test_an_atomic_file_whose_close_fails_again_leaves_no_temp_file")),
    Fault("an export write that fails", "`train`, `export`",
          "one line naming the file; the folder loses its `COMPLETE` marker first, so it never looks finished; "
          "no temporary file",
          "the export (rerun it from the checkpoint)",
          ("tests/test_write_faults.py::test_an_export_write_that_fails_names_the_file_and_never_looks_complete",)),
    Fault("a shard write that fails", "`ingest`",
          "one line `bootstap ingest: error: could not write FILE: ...`, exit 2; the manifest on disk is unchanged "
          "and lists only complete shards; the input is redone on the next run",
          "that input's shards of this run",
          ("tests/test_input_faults.py::test_a_shard_write_that_fails_is_one_line_and_the_manifest_keeps_only_complete_shards",)),
    Fault("a manifest write that fails", "`ingest`",
          "one line naming `manifest.json`, exit 2; the previous manifest is kept; no temporary file",
          "this run's additions to the manifest (redone)",
          ("tests/test_input_faults.py::test_a_manifest_write_that_fails_is_one_line_and_keeps_the_previous_manifest",)),
    Fault("SIGKILL while `prune` removes an old checkpoint", "`train`",
          "the folder is renamed out of the `step-*` names before it is deleted, so it never has a marker "
          "without its state; the next start removes the rest",
          "nothing (the checkpoint was being removed)",
          ("tests/test_write_faults.py::test_a_pruned_folder_loses_its_marker_before_its_state",)),
    Fault("a symlink loop among the inputs", "`ingest`, `train`",
          "one line naming the link; the good inputs beside it are read",
          "nothing",
          ("tests/test_write_faults.py::test_a_symlink_loop_is_one_line_and_the_good_inputs_beside_it_are_read",
           "tests/test_write_faults.py::test_ingest_and_train_read_past_a_symlink_loop")),
    Fault("a broken link in a watched folder", "`ingest --watch`",
          "said once per link, not at every poll (again if it is fixed and breaks again)",
          "nothing",
          ("tests/test_watch.py::test_a_broken_link_is_said_once_over_many_polls",)),
    Fault("a faststart mp4 cut to half", "`track`",
          "one line \"decoded N of M frames\" naming the file; `tracks.json` records `decoded_frames` and "
          "`claimed_frames`",
          "the frames past the cut",
          ("tests/test_input_faults.py::test_track_on_a_truncated_faststart_mp4_says_how_many_frames_decoded",)),
    Fault("a camera topic whose image size changes mid-log", "`ingest`, `train`, `inspect`, `track`",
          "cut, not resized: said once per topic with the frame index and time; no clip spans the change; "
          "`track` tracks the frames before it",
          "`track`: the frames after the change",
          ("tests/test_input_faults.py::test_ingest_cuts_a_topic_at_a_size_change_and_says_so_once",
           "tests/test_input_faults.py::test_training_clips_never_span_a_size_change",
           "tests/test_input_faults.py::test_track_stops_at_a_size_change_and_says_where",
           "tests/test_input_faults.py::test_inspect_lists_a_size_change")),
]
