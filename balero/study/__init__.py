"""The whole study of the paper, end to end: demonstrations -> template library -> execution on the arm.

``run_study(StudyConfig(...))`` is what ``balero run`` calls (:mod:`balero.study.pipeline`); it reads as the list of
its stages, each a function with a typed result (``learn_stage`` -> :class:`Learned`, ``generate_stage`` ->
:class:`Generated`, ``execute_stage`` -> :class:`Executed`, ``report_stage`` -> the report; ``replay_stage``
re-records the replays on its own),
each timed in the report:

1. **load** the demonstrations (the shipped default dataset unless told otherwise);
2. **learn** the library: restarts over seeds and initial component counts (the paper's 20..50), H = 35,
   in parallel over restarts, keeping the one with the highest bound at the end of template selection
   (``selection_bound``, docs/math.md §9.6); the learner never sees the style labels;
   then the **agreement** of its partition with the presenter's style labels (ARI, NMI, confusion table);
3. **generation**: per template, movements sampled the paper's way, and (by default) movements conditioned on
   a catch predicted by the ball's forward model (``balero.conditioning``); recognition by the library, DTW
   resemblance to members;
4. **execution**: each generated movement through template source -> inverse dynamics -> arm in Drake, with
   and without the Jacobian-transpose correction (same movement both ways): the catch-conditioned ones are the
   study's headline figures, the paper-sampled ones are reported beside them; plus the template's noise-free
   mean movement and a few member recordings replayed, to tell *why* a template falls short; one Meshcat
   replay per template, recorded from one of these episodes as it runs;
5. **report**: ``report.json``, ``summary.md`` and figures in ``out``.

The package, one job a module: :mod:`~balero.study.config` (settings, data read, output folder),
:mod:`~balero.study.learning` (the fit), :mod:`~balero.study.movements` (sampled and catch-conditioned movements),
:mod:`~balero.study.episodes` (Drake episodes in worker processes), :mod:`~balero.study.diagnosis` (why a template
falls short), :mod:`~balero.study.report` (report, summary, figures), :mod:`~balero.study.pipeline` (the stages).
"""

from balero.study.config import OUTPUT_MARKER, StudyConfig, StudyData, check_output_folder, load_dataset, study_data
from balero.study.diagnosis import diagnose
from balero.study.episodes import execute, run_episode
from balero.study.learning import learn_library
from balero.study.movements import condition_movements, generate_movements
from balero.study.pipeline import (
    Executed,
    Generated,
    Learned,
    execute_stage,
    generate_stage,
    learn_stage,
    replay_stage,
    replay_tasks,
    report_stage,
    run_study,
)
from balero.study.report import REPORT_FORMAT, REPORT_VERSION, restarts_table, summary_markdown

__all__ = [
    "OUTPUT_MARKER", "REPORT_FORMAT", "REPORT_VERSION", "Executed", "Generated", "Learned", "StudyConfig", "StudyData",
    "check_output_folder", "condition_movements", "diagnose", "execute", "execute_stage", "generate_movements",
    "generate_stage", "learn_library", "learn_stage", "load_dataset", "replay_stage", "replay_tasks",
    "report_stage", "restarts_table", "run_episode", "run_study", "study_data", "summary_markdown",
]
