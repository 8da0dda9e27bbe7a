"""The estimator: a variational-Bayes Dirichlet mixture of Bayesian LGSSMs ([CKP08] §2, docs/math.md).

:class:`BayesianLGSSMMixture` validates its arguments (:mod:`balero.learn.settings`), runs its restarts
(:mod:`balero.learn.engine`, in worker processes with :mod:`balero.learn.pool`), keeps one, and answers questions
about the fitted templates: scores, assignments, samples.
"""

from __future__ import annotations

import numbers
import os
import warnings

import numpy as np
from scipy.special import logsumexp
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from balero.learn import engine, parameters
from balero.learn.data import (
    Standardisation,
    check_sample_request,
    fit_standardisation,
    pack_sequences,
    standardised,
    validate_sequences,
)
from balero.learn.engine import RestartState
from balero.learn.generation import rollout
from balero.learn.phase import fit_duration_law, resampling_matrix, to_phase
from balero.learn.pool import run_in_processes
from balero.learn.shape_law import fit_shape_data, shape_law
from balero.learn.templates import (
    automatic_n_templates,
    cut_at,
    identity_tree,
    merge_tree_from_summaries,
    movement_features,
    movement_summaries,
)
from balero.learn.settings import (
    as_int,
    check_init_labels,
    component_index,
    fit_settings,
    n_components_list,
    phase_grid,
    velocity_index,
    restart_seeds,
    template_request,
)

class ConvergenceWarning(UserWarning):
    """A restart stopped at ``max_iter`` before the relative bound change fell below ``tol``."""



class BayesianLGSSMMixture(BaseEstimator):
    """Variational-Bayes Dirichlet mixture of Bayesian linear Gaussian state-space models.

    Each component (a motion template) is the LGSSM h_1 ~ N(mu_1, Sigma), h_t = A h_{t-1} + N(mu_t, Sigma_H),
    v_t = B h_t + N(0, Sigma_V) with ARD priors on A and B; components are mixed under a collapsed symmetric
    Dirichlet and surplus ones die during fitting ([CKP08] §2; docs/math.md). Observations are standardised per
    dimension; everything returned (``sample``) is in the original units.

    Two departures from the paper are options (docs/math.md §15, measured in docs/bound-analysis.md §10):
    templates indexed by the *phase* of the movement instead of time (``time_base="phase"``: every sequence is
    resampled to ``phase_frames`` frames and each template has a log-normal duration law), and a *coarsened*
    likelihood under which each sequence weighs as at most ``evidence_frames`` frames. :data:`balero.learn.LEARNERS`
    names three settings: ``"time"`` (the defaults), ``"paper"`` ([CKP08]'s model: free mu_t) and ``"phase"``.

    Args:
        n_components: initial number of components K0, or a sequence of values each restarted ``n_init`` times
            ([CKP08] used 20 to 50). Default 20.
        hidden_dim: H, the hidden dimension. Default 35.
        max_iter: maximum VB iterations per restart. Default 300.
        tol: stop when |Delta F| <= tol |F|. Default 1e-6.
        n_init: restarts per value of ``n_components``; the restart with the highest ``selection_bound`` (the bound
            at the end of the ``mu_mode`` phase, before any free-mu_t refinement; docs/math.md §9.6) is kept.
        init_params: ``"kmeans"`` (k-means++ on trajectory and lag-covariance features, one seeding and 25 Lloyd
            steps), ``"kmeans10"`` (scikit-learn's k-means on the same features: ten k-means++ seedings run to
            convergence, the lowest inertia kept; a start that mixes styles less often on the shipped
            demonstrations, but that generalises worse than ``"mixed"`` by the procedure that fixes the template
            rule's constants, docs/benchmarks.md §9), ``"random"``
            (Dirichlet(1) responsibilities) or ``"mixed"`` (the ``n_init`` restarts of each ``n_components``
            alternate the two, k-means first). Default ``"mixed"``: k-means starts can leave a cluster split in
            a local optimum that random starts avoid (and the bound then picks the right one). Or an (N,) array of
            integer labels < ``n_components``, one per sequence in the order given to ``fit`` (a previous
            clustering, or known classes): every restart then starts from q(z^n) with weight 0.999 on its label
            (``balero.learn.initialization.LABEL_INIT_WEIGHT``), and the bound decides from there. Comparing its
            bound with free restarts tells a search problem (the labels' fit has the higher bound) from a model
            one (``benchmarks/bound_vs_labels.py``).
        assignment_update: ``"exact"`` (Poisson-binomial expectation: an exact coordinate ascent, the bound never
            decreases) or ``"second_order"`` (the paper's expansion). Default ``"exact"``.
        mu_mode: treatment of the hidden-noise means mu_{2:T} (docs/math.md §12 risk): ``"free"`` (the paper's
            unpenalised type-II ML point estimates: each template's mean trajectory, in phase), ``"zero"``
            (mu_t = 0: the templates are autonomous LGSSMs started at mu_1) or ``"bayes"`` (Gaussian prior
            N(0, I/lambda) and a Gaussian q(mu), so that each mu_t pays its Occam factor; see
            :mod:`balero.learn.parameters`). Default ``"zero"``, the only mode that found the true number of
            clusters in every recovery experiment on time-indexed templates: ``"free"`` splits clusters of plain
            LGSSM data (its best-bound restart had 5-6 templates for 3 true ones), ``"bayes"`` merged 9
            Balero-like styles (T 400-600, V=14, H=35) into 3-4. On the phase grid ``"free"`` is the mode that
            tells shapes apart (``LEARNERS["phase"]``, docs/bound-analysis.md §10).
        mu_precision: starting lambda of ``mu_mode="bayes"`` (standardised hidden units). Default 1.0.
        learn_mu_precision: type-II ML for lambda. Default True.
        mu_burn_in: rounds during which lambda is held at ``mu_precision`` before it is learned. Default 20.
        mu_refine_iter: after the ``mu_mode`` phase, rounds with mu_t as free type-II ML estimates (the paper's
            model), so that noise-free template means follow their members' mean trajectory; 0 keeps the
            ``mu_mode`` model. The surplus components are pruned by then, so this cannot split clusters. Default
            50.
        hold_assignments: rounds, from a k-means or label start, during which q(z) stays at its start and only
            q(Theta) and the hyperparameters are updated, so that every starting component first fits its own
            cluster (docs/math.md §9.5). Without it, where movements have few recordings each, one component that
            explains several movements through different initial states takes their recordings over in the first
            rounds, and the tree of §16 cannot undo a component that mixes movements. Random starts, and fits
            with ``mu_mode="free"`` (whose components follow their members' mean movement and do not take others
            over), are not held. 0 updates q(z) from the first round (the earlier default). Default 30.
        refine_restarts: ``"kept"`` (default) refines only the restart kept, after the restarts, since they are
            compared by ``selection_bound_`` before the refinement (this saves the other restarts'
            ``mu_refine_iter`` rounds; the result equals refining all of them, up to rounding); ``"all"`` refines
            every restart, so that ``restarts_`` shows each one's bound after refinement too.
        hidden_noise_prior: (shape, rate) of the Gamma prior on each hidden-noise precision. Default (1e-3, 1e-3).
        obs_noise_prior: (shape, rate) for the observation-noise precisions. Default (1e-3, 1e-3).
        initial_noise_prior: (shape, rate) for the initial-state precisions. Default (1.0, 1.0).
        initial_mean_precision: omega, the prior precision scale of mu_1. Default 1.0.
        learn_initial_mean_precision: type-II ML for omega. Default False.
        concentration: starting Dirichlet concentration gamma. Default 1.0.
        learn_concentration: type-II ML for gamma (Minka's fixed point). Default True.
        learn_ard: type-II ML for the ARD precisions alpha, beta. Default True.
        component_batch_size: components smoothed together (memory ~ batch * T * N * H * 8 bytes a buffer).
            Default 8.
        merge_moves: merge moves at the end of the template-selection phase (docs/math.md §14; the model and its
            bound are unchanged): each round tries this many candidate pairs of templates, most promising first,
            merging one into the other and re-estimating for up to ``merge_iter`` rounds; a merge is kept only if
            it raises F, then a new round starts. VB otherwise keeps a true cluster split over two components when
            no single update joins them (docs/math.md §12: a related risk). 0 (the default) disables them: on the
            shipped demonstrations they merge distinct styles too (from 11 templates to 2, each merge raising F
            against the unmerged fit given the same rounds), so the bound of ``mu_mode="zero"`` templates does
            not prefer the styles there; see docs/bound-analysis.md.
        merge_iter: VB rounds given to each merge candidate. Default 20.
        merge_tol: relative tolerance for merging the backward covariance passes of different lengths (0: never
            merge, fully exact). Default 1e-13.
        steady_state_tol: relative tolerance under which the Riccati recursion is treated as converged and held
            constant (0: never, fully exact). At 1e-13 results equal the full recursion to rounding. Default 1e-13.
        time_base: ``"time"`` (default): the paper's time-indexed templates. ``"phase"``: each sequence is resampled to ``phase_frames`` frames from its first to
            its last frame, so a template is indexed by the movement's phase and its members' tempo differences do
            not blur it; each template also learns a log-normal law of its members' durations, which
            ``predict`` adds as evidence and ``sample`` plays movements back at (docs/math.md §15).
        phase_frames: frames of the phase grid (``time_base="phase"``). Default 100.
        velocity_columns: indices of the columns that are time derivatives of others (velocities, per second),
            or None (default). With ``time_base="phase"`` they are modelled per movement, not per second: each
            sequence's velocities are multiplied by its T_n - 1 frames before resampling (a movement performed
            faster has larger velocities but the same phase derivative), and a movement played back over T frames
            divides them by T - 1, so generated velocities stay consistent with their angles at any duration
            (docs/math.md §15.4). No effect on time-indexed templates, whose steps are already in real time.
        evidence_frames: coarsening (docs/math.md §15): each sequence's likelihood is raised to the power
            beta_n = min(1, evidence_frames / T_n), T_n its frames in the model (``phase_frames`` in phase), so
            that a sequence weighs as at most this many frames in q(z), q(Theta) and the bound. The frames of one
            recording are not independent evidence about a template, and counting each one over-trusts the model:
            it splits templates whenever members differ in some detail. Default None: the full likelihood (the
            paper). docs/bound-analysis.md §10 measures it: on BasicMotions (``hidden_dim=6``) 20 finds the 4
            activities where the full likelihood finds 15 templates; on the shipped demonstrations it merges
            styles.
        likelihood_power: tempering (docs/math.md §15.3): every sequence's likelihood is raised to this power
            beta in (0, 1] (with ``evidence_frames`` too, to the smaller of the two), so a sequence weighs as
            beta times its frames. It sets how different two groups of movements must be to be two templates.
            Default 1.0: the full likelihood (the paper). docs/bound-analysis.md §11 measures it: on the shipped
            demonstrations 0.2 gives 9 templates from 20 starting components, but the bound then prefers the 3-5
            templates that more starting components reach.
        n_templates: the library's number of templates (docs/math.md §16): None (default) for the automatic cut of
            the merge tree over the components (:mod:`balero.learn.templates`: two groups are one template while
            they are close both in their dynamics and in their mean movements), an int K for exactly K, or a
            (lo, hi) range for the automatic cut kept within it. K cannot exceed the components the bound kept
            (a ``ValueError`` then says so).
        template_rule: ``"tree"`` (default): templates are groups of components, cut from the merge tree;
            ``"components"``: every component the bound keeps is a template (balero before templates, and the
            paper's learner).
        random_state: None, an int or a ``np.random.Generator``; every restart's seed is spawned from it with
            ``np.random.SeedSequence``, so results do not depend on ``n_jobs``.
        warm_start: continue from the fitted state (same sequences) instead of restarting.
        verbose: 0 silent; 1 progress bars (bound and number of live templates).
        n_jobs: worker processes for the restarts (-1: all cores), each with one BLAS thread (joblib's loky
            processes, :mod:`balero.parallel`). Inside ``with joblib.parallel_config(backend="dask"):`` (or any
            other backend) the restarts run on that backend instead, whatever n_jobs is. Default 1.

    Attributes (after ``fit``; components are relabelled 0..n_components_-1 by decreasing weight, templates
    0..n_templates_-1 by decreasing weight too):
        n_components_: number of surviving components (the LGSSMs the bound fitted).
        n_templates_: number of templates: groups of components (docs/math.md §16), by ``n_templates`` and
            ``template_rule``.
        template_of_: (n_components_,) the template of each component.
        template_weights_: (n_templates_,) each template's weight (its components' weights summed).
        template_n_timesteps_: (n_templates_,) the frames ``sample(template=t)`` plays a movement over by default.
        template_tree_: the :class:`~balero.learn.templates.MergeTree` over the components (its merges, their
            separations in the two views); :meth:`recut` cuts it anew.
        weights_: (n_components_,) predictive mixture weights (R_k + g) / sum_j (R_j + g).
        lower_bound_, lower_bounds_, n_iter_, converged_: the kept restart's final bound, its bound after every
            E-step, its number of update rounds and whether it met ``tol``.
        active_components_: (n_components_,) indices, among the kept restart's K0 initial components, of the
            survivors.
        restarts_: list of dicts (n_components, init, seed, lower_bound, selection_bound, n_templates, n_iter,
            converged, merges, merge_trials, seconds: its wall time, refined: whether it had the free-mu_t
            refinement), one per restart, in the order of ``n_components`` (with ``n_jobs`` > 1 the largest K0
            runs first). The kept restart has the highest ``selection_bound``, the bound at the end of the
            ``mu_mode`` phase (equal to ``lower_bound`` for a restart not refined).
        selection_bound_: that bound for the kept restart.
        responsibilities_: (N, n_components_) q(z) of the training sequences.
        A_, B_: (n_components_, H, H), (n_components_, V, H) posterior means of A and B (standardised units).
        mu_: (n_components_, T, H) hidden-noise means (``mu_[:, 0]`` unused); initial_mean_: (n_components_, H).
        hidden_noise_precision_, obs_noise_precision_, initial_precision_: posterior means of the precisions.
        alpha_, beta_: ARD precisions; pruned_hidden_dims_: list of arrays of pruned hidden dimensions.
        spectral_radius_: (n_components_,) spectral radius of each A_.
        gamma_: learned concentration; n_timesteps_: (n_components_,) the length, in frames, ``sample`` plays each
            component at by default: with ``time_base="phase"`` its nominal duration (the members' geometric mean),
            with ``"time"`` its longest member.
        duration_law_: with ``time_base="phase"``, the :class:`~balero.learn.phase.DurationLaw` of every template
            (None with ``"time"``); ``sample_durations`` draws from it.
        mean_, scale_: (V,) the per-dimension standardisation.
        bound_decreases_: list of dicts (iteration, decrease, step) for any decrease of the bound (pruning
            steps excepted).
        prune_iterations_: indices i into lower_bounds_ after which an update round dropped dead components (the
            bound may move by their residual mass there, docs/math.md §8).
        phase_switches_: indices into lower_bounds_ of the bound re-evaluated when mu_t is unfrozen
            (``mu_refine_iter``); lower_bounds_ is non-decreasing within each phase.
        bound_terms_: what the final bound ``lower_bound_`` is made of, a dict: ``data_fit`` (sum over sequences
            and templates of q(z) times the expected log-likelihood under q(Theta), whose parameter-uncertainty
            offsets are included), ``parameter_kl`` (per template, KL of q(Theta_k) from its prior),
            ``assignment_prior`` (E log p(z) under the Dirichlet), ``assignment_entropy`` (of q(z)) and ``total``
            = data_fit + assignment_prior + assignment_entropy - sum(parameter_kl). ``benchmarks/bound_vs_labels.py``
            compares partitions by these terms. None for a model saved before it existed.
        merges_: the merge moves kept for the kept restart (``merge_moves``), each a dict with the merged
            components (``kept``, ``absorbed``, indices of the initial components), ``bound_before``,
            ``bound_unmerged`` (the incumbent given the same rounds), ``bound_after``, the VB ``rounds`` it took
            and ``iteration``: the index into lower_bounds_ of the bound after the merge stage (that of the last
            kept merge; lower_bounds_ only rises there).
    """

    def __init__(
        self,
        n_components=20,
        hidden_dim=35,
        *,
        max_iter=300,
        tol=1e-6,
        n_init=1,
        init_params="mixed",
        assignment_update="exact",
        mu_mode="zero",
        mu_precision=1.0,
        learn_mu_precision=True,
        mu_burn_in=20,
        mu_refine_iter=50,
        hold_assignments=30,
        refine_restarts="kept",
        hidden_noise_prior=(1e-3, 1e-3),
        obs_noise_prior=(1e-3, 1e-3),
        initial_noise_prior=(1.0, 1.0),
        initial_mean_precision=1.0,
        learn_initial_mean_precision=False,
        concentration=1.0,
        learn_concentration=True,
        learn_ard=True,
        component_batch_size=8,
        merge_moves=0,
        merge_iter=20,
        merge_tol=1e-13,
        steady_state_tol=1e-13,
        time_base="time",
        phase_frames=100,
        velocity_columns=None,
        evidence_frames=None,
        likelihood_power=1.0,
        n_templates=None,
        template_rule="tree",
        random_state=None,
        warm_start=False,
        verbose=0,
        n_jobs=1,
    ):
        self.n_components = n_components
        self.hidden_dim = hidden_dim
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.init_params = init_params
        self.assignment_update = assignment_update
        self.mu_mode = mu_mode
        self.mu_precision = mu_precision
        self.learn_mu_precision = learn_mu_precision
        self.mu_burn_in = mu_burn_in
        self.hold_assignments = hold_assignments
        self.mu_refine_iter = mu_refine_iter
        self.refine_restarts = refine_restarts
        self.hidden_noise_prior = hidden_noise_prior
        self.obs_noise_prior = obs_noise_prior
        self.initial_noise_prior = initial_noise_prior
        self.initial_mean_precision = initial_mean_precision
        self.learn_initial_mean_precision = learn_initial_mean_precision
        self.concentration = concentration
        self.learn_concentration = learn_concentration
        self.learn_ard = learn_ard
        self.component_batch_size = component_batch_size
        self.merge_moves = merge_moves
        self.merge_iter = merge_iter
        self.merge_tol = merge_tol
        self.steady_state_tol = steady_state_tol
        self.time_base = time_base
        self.phase_frames = phase_frames
        self.velocity_columns = velocity_columns
        self.evidence_frames = evidence_frames
        self.likelihood_power = likelihood_power
        self.n_templates = n_templates
        self.template_rule = template_rule
        self.random_state = random_state
        self.warm_start = warm_start
        self.verbose = verbose
        self.n_jobs = n_jobs

    # -- fitted state (sklearn's check_is_fitted) ---------------------------------------------------------------

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "post_")

    def _check_fitted(self):
        """Raise ``sklearn.exceptions.NotFittedError`` (a ValueError and an AttributeError) before ``fit``."""
        check_is_fitted(self)

    # -- fitting -------------------------------------------------------------------------------------------------

    def fit(self, sequences):
        """Fit the mixture (all restarts) and keep the restart with the highest ``selection_bound``.

        Args:
            sequences: a list of (n_timesteps_i, obs_dim) arrays (n_timesteps_i >= 2) or an
                (n_sequences, n_timesteps, obs_dim) array.

        Returns:
            self.

        Raises:
            ValueError: on bad input or parameters (the message names the problem).
        """
        seqs = validate_sequences(sequences)
        settings = fit_settings(self)
        templates_request = template_request(self.n_templates, self.template_rule)
        self._velocity_index(seqs[0].shape[1])  # a bad velocity_columns is named before any work
        recorded = seqs
        seqs, durations = self._on_model_grid(seqs)
        n_init = as_int("n_init", self.n_init, 1)
        n_jobs = -1 if self.n_jobs == -1 else as_int("n_jobs", self.n_jobs, 1)
        Ks = n_components_list(self.n_components)
        N = len(seqs)
        if self.warm_start and hasattr(self, "post_"):
            return self._fit_warm(recorded, settings)  # it puts them on the model's grid itself
        if max(Ks) > N:
            warnings.warn(
                f"n_components={max(Ks)} exceeds the number of sequences ({N}); using at most {N} components",
                UserWarning,
                stacklevel=2,
            )
            Ks = [min(K, N) for K in Ks]
        standardisation = fit_standardisation(seqs)
        data, order = pack_sequences(seqs, standardisation)
        jobs = [K for K in Ks for _ in range(n_init)]
        init = settings.init_params
        if isinstance(init, np.ndarray):
            check_init_labels(init, N, Ks)
            # every restart starts from the given assignments (in the packed order); they differ only by K0
            inits, job_settings = ["labels"] * len(jobs), [settings._replace(init_params=init[order])] * len(jobs)
        else:
            # "mixed": the restarts of each n_components alternate k-means and random starts (k-means first)
            inits = [("kmeans" if i % 2 == 0 else "random") if init == "mixed" else init
                     for _ in Ks for i in range(n_init)]
            job_settings = [settings._replace(init_params=name) for name in inits]
        # Only the kept restart needs the free-mu_t refinement (restarts are compared before it), so with several
        # restarts it runs once, after the choice.
        # The templates' merge tree is built on the kept restart's state before the refinement too (docs/math.md §16).
        refine_kept = (settings.mu_refine_iter > 0 and settings.priors.mu_mode != "free"
                       and settings.refine_restarts == "kept")
        if refine_kept:
            job_settings = [st._replace(mu_refine_iter=0) for st in job_settings]
        seeds = restart_seeds(self.random_state, len(jobs))
        data_arrays = (data.v, data.lengths)
        workers = min((os.cpu_count() or 1) if n_jobs == -1 else n_jobs, len(jobs))
        from balero.parallel import active_backend

        if workers <= 1 and not active_backend()[0]:  # inside joblib.parallel_config: on that backend
            show = self.verbose > 0
            results = [
                engine.seeded_restart(data_arrays, st, K, seed, show) for st, K, seed in zip(job_settings, jobs, seeds)
            ]
        else:
            job_settings = [st._replace(n_threads=1) for st in job_settings]  # the workers share the cores
            results = run_in_processes(data_arrays, job_settings, jobs, seeds, workers, self.verbose)
        # Restarts are compared by the bound of the mu_mode phase: the free-mu refinement favours restarts with more
        # templates (each gains from its own mean trajectory), the very docs/math.md §12 risk the mu_mode avoids.
        best = int(np.argmax([res.selection_bound for res in results]))
        selected = results[best]
        if refine_kept:
            progress = None
            if self.verbose > 0:
                from tqdm.auto import tqdm

                # one bound re-evaluated, then one per round
                progress = tqdm(total=settings.mu_refine_iter + 1, desc="refining mu_t", leave=False)
            try:
                # the shared settings: the restart's own differ only in how it started and its thread count
                results[best] = engine.refine_restart(data, settings, results[best], progress)
            finally:
                if progress is not None:
                    progress.close()
        self.restarts_ = [
            dict(
                n_components=K,
                init=init,
                seed=res.seed,
                lower_bound=res.lower_bound,
                selection_bound=res.selection_bound,
                n_templates=int(res.n_templates),
                n_iter=res.n_iter,
                converged=res.converged,
                merges=len(res.merges),
                merge_trials=int(res.merge_trials),
                seconds=float(res.seconds),
                refined=bool(res.phase_switches),
            )
            for K, init, res in zip(jobs, inits, results)
        ]
        for res in results:
            if not res.converged:
                warnings.warn(
                    f"a restart (n_components={res.K0}) did not converge in max_iter={settings.max_iter} "
                    "iterations; increase max_iter or tol",
                    ConvergenceWarning,
                    stacklevel=2,
                )
                break
        self._store(results[best], data, order, standardisation, durations)
        engine.clear_workspace()
        self._build_templates(selected, results[best], data, order, templates_request)
        self.shape_data_ = fit_shape_data(recorded)
        return self

    def _on_model_grid(self, seqs, standardisation=None):
        """(the sequences as the mixture models them, their lengths in frames): resampled to the phase grid with
        ``time_base="phase"`` (:mod:`balero.learn.phase`), as they are with ``"time"``. With ``standardisation``
        (phase only) the recorded frames are standardised before resampling, so an overflow is named at its
        recorded step before resampling blends it into its neighbours; resampling commutes with the affine map."""
        frames = phase_grid(self)
        durations = np.array([s.shape[0] for s in seqs], dtype=np.int64)
        if frames is None:
            return seqs, durations
        seqs = self._velocities_per_movement(seqs)
        if standardisation is not None:
            seqs = [standardised(seq, i, standardisation) for i, seq in enumerate(seqs)]
        return to_phase(seqs, frames), durations

    def _velocity_index(self, obs_dim) -> np.ndarray:
        """The validated ``velocity_columns`` as an int array (empty when None or time-indexed)."""
        idx = velocity_index(self.velocity_columns, obs_dim)
        return idx if phase_grid(self) is not None else idx[:0]

    def _velocities_per_movement(self, seqs):
        """The sequences (recorded units) with their velocity columns times T_n - 1 (docs/math.md §15.4)."""
        idx = self._velocity_index(seqs[0].shape[1])
        if idx.size == 0:
            return seqs
        out = []
        for seq in seqs:
            seq = seq.copy()
            seq[:, idx] *= seq.shape[0] - 1
            out.append(seq)
        return out

    def _played_units(self, n_timesteps):
        """(scale, mean) that map standardised frames of a movement played over ``n_timesteps`` frames to
        recorded units: per-movement velocities are divided by ``n_timesteps - 1`` (per second again;
        docs/math.md §15.4)."""
        idx = self._velocity_index(self.mean_.size)
        if idx.size == 0:
            return self.scale_, self.mean_
        scale, mean = self.scale_.copy(), self.mean_.copy()
        per_frame = 1.0 / max(int(n_timesteps) - 1, 1)
        scale[idx] *= per_frame
        mean[idx] *= per_frame
        return scale, mean

    def _fit_warm(self, seqs, settings):
        recorded = seqs
        seqs, durations = self._on_model_grid(seqs)
        if len(seqs) != self.responsibilities_.shape[0] or seqs[0].shape[1] != self.mean_.size:
            raise ValueError(
                f"warm_start needs the same sequences as the previous fit ({self.responsibilities_.shape[0]} "
                f"sequences of {self.mean_.size} columns), got {len(seqs)} of {seqs[0].shape[1]}"
            )
        if getattr(self, "mu_refined_", False):  # the model already has free mu_t: continue in that model
            settings = settings._replace(priors=settings.priors._replace(mu_mode="free"), mu_refine_iter=0)
        standardisation = Standardisation(self.mean_, self.scale_)
        data, order = pack_sequences(seqs, standardisation)
        if data.v.shape[0] != self.mu_.shape[1]:
            raise ValueError("warm_start needs sequences of the same lengths as the previous fit")
        state = RestartState(
            r=self.responsibilities_[order],
            post=self.post_,
            hyper=self.hyper_,
            gamma=self.gamma_,
            K0=self.K0_,
            components=self.active_components_,
            n_iter=len(self.lower_bounds_) - 1,
        )
        progress = None
        if self.verbose > 0:
            from tqdm.auto import tqdm

            progress = tqdm(total=settings.max_iter + 1, desc="warm start", leave=False)
        res = engine.run_restart(data, settings, state, settings.max_iter, progress)
        engine.clear_workspace()
        if progress is not None:
            progress.close()
        prev = list(getattr(self, "lower_bounds_", []))
        # n_iter_ counts this call's rounds, as after a fresh fit
        self._store(res._replace(n_iter=res.n_iter - state.n_iter), data, order, standardisation, durations)
        self.lower_bounds_ = prev + self.lower_bounds_
        self._build_templates(res, res, data, order, template_request(self.n_templates, self.template_rule))
        self.shape_data_ = fit_shape_data(recorded)
        return self

    def _store(self, res: RestartState, data, order, standardisation, durations):
        """Relabel the survivors by decreasing weight and set the fitted attributes."""
        r = res.r
        g = res.gamma / res.K0
        mass = r.sum(axis=0) + g
        relabel = np.argsort(-mass, kind="stable")
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        self.post_ = parameters.take(res.post, relabel)
        self.hyper_ = parameters.take(res.hyper, relabel)
        self.gamma_ = float(res.gamma)
        self.K0_ = int(res.K0)
        self.weights_ = mass[relabel] / mass.sum()
        self.responsibilities_ = r[:, relabel][inv]
        self.active_components_ = np.asarray(res.components)[relabel]
        self.n_components_ = int(r.shape[1])
        self.lower_bound_ = float(res.lower_bound)
        self.selection_bound_ = float(res.selection_bound)
        self.lower_bounds_ = [float(x) for x in res.lower_bounds]
        self.n_iter_ = int(res.n_iter)
        self.converged_ = bool(res.converged)
        self.bound_decreases_ = list(res.decreases)
        self.prune_iterations_ = list(res.prune_iterations)
        self.phase_switches_ = list(res.phase_switches)
        self.merges_ = [dict(m) for m in res.merges]
        terms = res.bound_terms
        self.bound_terms_ = None if terms is None else {
            **terms, "parameter_kl": [terms["parameter_kl"][k] for k in relabel]}
        self.mu_refined_ = bool(self.phase_switches_) or self.mu_mode == "free" or bool(getattr(self, "mu_refined_", False))
        self.mean_, self.scale_ = standardisation.mean, standardisation.scale
        if phase_grid(self) is not None:
            self.duration_law_ = fit_duration_law(self.responsibilities_, np.log(durations))
            self.n_timesteps_ = self.duration_law_.nominal_frames()
            return
        self.duration_law_ = None
        labels = np.argmax(self.responsibilities_, axis=1)
        lengths = data.lengths[inv]
        self.n_timesteps_ = np.array(
            [
                int(lengths[labels == k].max()) if np.any(labels == k) else int(lengths.max())
                for k in range(self.n_components_)
            ]
        )

    # -- fitted summaries ----------------------------------------------------------------------------------------

    @property
    def A_(self):
        self._check_fitted()
        return self.post_.A

    @property
    def B_(self):
        self._check_fitted()
        return self.post_.B

    @property
    def mu_(self):
        self._check_fitted()
        return self.hyper_.mu

    @property
    def initial_mean_(self):
        self._check_fitted()
        return self.post_.m1

    @property
    def hidden_noise_precision_(self):
        self._check_fitted()
        return self.post_.a_H / self.post_.b_H

    @property
    def obs_noise_precision_(self):
        self._check_fitted()
        return self.post_.a_V / self.post_.b_V

    @property
    def initial_precision_(self):
        self._check_fitted()
        return self.post_.a_1 / self.post_.b_1

    @property
    def alpha_(self):
        self._check_fitted()
        return self.hyper_.alpha

    @property
    def beta_(self):
        self._check_fitted()
        return self.hyper_.beta

    @property
    def pruned_hidden_dims_(self):
        self._check_fitted()
        return parameters.pruned_hidden_dimensions(self.hyper_)

    @property
    def spectral_radius_(self):
        self._check_fitted()
        return np.max(np.abs(np.linalg.eigvals(self.post_.A)), axis=1)

    @property
    def obs_dim_(self):
        self._check_fitted()
        return self.mean_.size

    # -- inference on (new) sequences ---------------------------------------------------------------------------

    def predictive_posterior(self):
        """q(Theta) as the law of a *new* recording: ``post_`` with each component's hidden-noise variance widened
        by (N_k + 1) / max(N_k - 1, 1), N_k its members (the responsibilities summed), where mu_t is a free point
        estimate (docs/math.md §16.3).

        A free mu_t is its N_k members' mean innovation, step by step, so their hidden noise is estimated around a
        mean fitted to them (biased low by (N_k - 1) / N_k, as the variance of a sample around its own mean) and a
        recording not among them deviates from that estimated mean by a further 1 / N_k of the noise. Without the
        correction a component of few members explains its own recordings well and the next one of the same
        movement badly, and new recordings go to the components of many members. ``predict``, ``predict_proba``,
        ``score_samples`` and the recogniser use this law; the fit's bound and the merge tree use ``post_``.
        """
        self._check_fitted()
        if not getattr(self, "mu_refined_", False) or getattr(self, "responsibilities_", None) is None:
            return self.post_
        members = np.asarray(self.responsibilities_, float).sum(axis=0)
        widen = (members + 1.0) / np.maximum(members - 1.0, 1.0)
        return self.post_._replace(b_H=self.post_.b_H * widen[:, None])

    def _loglik(self, sequences, law: str = "predictive"):
        """L_nk (N, n_components_) of sequences under q(Theta): as new recordings (``law="predictive"``,
        :meth:`predictive_posterior`) or under the fitted ``post_`` itself (``"fitted"``, the bound's L_nk)."""
        self._check_fitted()
        post = self.predictive_posterior() if law == "predictive" else self.post_
        phase = phase_grid(self) is not None
        seqs = validate_sequences(sequences, obs_dim=self.mean_.size, min_length=2 if phase else 1)
        standardisation = Standardisation(self.mean_, self.scale_)
        if phase:  # standardised on the recorded frames, then packed as they are
            seqs, durations = self._on_model_grid(seqs, standardisation)
            standardisation = Standardisation(np.zeros_like(self.mean_), np.ones_like(self.scale_))
        else:
            seqs, durations = self._on_model_grid(seqs)
        data, order = pack_sequences(seqs, standardisation)
        hyper = self.hyper_
        T_new, T_mu = data.v.shape[0], hyper.mu.shape[1]
        if T_new > T_mu:
            warnings.warn(
                f"sequences longer than the training length ({T_new} > {T_mu} steps): mu_t = 0 beyond it",
                UserWarning,
                stacklevel=3,
            )
            mu = np.zeros((hyper.mu.shape[0], T_new, hyper.mu.shape[2]))
            mu_var = np.zeros_like(mu)
            mu[:, :T_mu] = hyper.mu
            mu_var[:, :T_mu] = hyper.mu_var
            hyper = hyper._replace(mu=mu, mu_var=mu_var)
        tols = (self.merge_tol, self.steady_state_tol)
        L, _ = engine.e_step(data, post, hyper, self.component_batch_size, tols, keep_covariances=False)
        L = L * engine.likelihood_power(data.lengths, self.evidence_frames, self.likelihood_power)[:, None]
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        L = L[inv]
        if phase:
            L = L + self.duration_law_.log_predictive(np.log(durations))
        return L

    def _log_weighted(self, sequences):
        return self._loglik(sequences) + np.log(self.weights_)

    def score_samples(self, sequences) -> np.ndarray:
        """Per-sequence lower bound on log p(v^n) of a new recording (standardised units): logsumexp_k (L_nk + log
        weights_k), L_nk under :meth:`predictive_posterior`.

        L_nk is the model's own: raised to the power beta_n of ``evidence_frames`` and, with
        ``time_base="phase"``, that of the sequence on the phase grid plus its duration's log-predictive
        (docs/math.md §15).

        Args:
            sequences: list of (n_timesteps_i, obs_dim) arrays or an (n_sequences, n_timesteps, obs_dim) array.

        Returns:
            (n_sequences,) bounds in nats.
        """
        return logsumexp(self._log_weighted(sequences), axis=1)

    def score(self, sequences) -> float:
        """Mean of :meth:`score_samples`."""
        return float(np.mean(self.score_samples(sequences)))

    def predict_proba(self, sequences) -> np.ndarray:
        """Posterior template probabilities, (n_sequences, n_templates_): each template's components summed."""
        return self._to_templates(self.predict_proba_components(sequences))

    def predict(self, sequences) -> np.ndarray:
        """Most probable template of each sequence, (n_sequences,) ints in 0..n_templates_-1."""
        return np.argmax(self.predict_proba(sequences), axis=1)

    def predict_proba_components(self, sequences) -> np.ndarray:
        """Posterior component probabilities q(z^n = k), (n_sequences, n_components_)."""
        lw = self._log_weighted(sequences)
        return np.exp(lw - logsumexp(lw, axis=1, keepdims=True))

    def predict_components(self, sequences) -> np.ndarray:
        """Most probable component of each sequence, (n_sequences,) ints in 0..n_components_-1."""
        return np.argmax(self._log_weighted(sequences), axis=1)

    def recognizer(self, law: str | None = None, **kwargs):
        """A recogniser of this model: the posterior over templates of a movement in progress, updated frame by
        frame (``update(frame)``), and the predicted rest of the movement under each template.

        Args:
            law: ``"shape"``: each template's shape law, built from its training members
                (:class:`~balero.learn.shape_recognizer.ShapeRecognizer`, docs/math.md §18); it recognises new
                recordings far more often than the LGSSMs do (docs/results.md §8). ``"lgssm"``: the templates'
                own LGSSMs, one filter step per component and frame
                (:class:`~balero.learn.streaming.TemplateRecognizer`, docs/math.md §17), whose posterior is
                ``predict_proba`` of the prefix. None (the default): ``"shape"`` where the model has shape data
                (every model this balero fits), ``"lgssm"`` for one saved by an earlier balero.
            **kwargs: passed to the recogniser: for ``law="lgssm"`` ``n_durations``, ``durations``,
                ``max_frames``; for ``law="shape"`` ``coarsening`` (the predicted rest's alpha, docs/math.md §18.4;
                None for the model's exact conditional mean).

        Raises:
            ValueError: on another ``law``, an option the recogniser does not take, or a model without shape data.
        """
        if law is None:
            law = "shape" if getattr(self, "shape_data_", None) is not None else "lgssm"
        if law == "lgssm":
            from balero.learn.streaming import TemplateRecognizer

            unknown = sorted(set(kwargs) - {"n_durations", "durations", "max_frames"})
            if unknown:
                raise ValueError(f"law='lgssm' takes only the options 'n_durations', 'durations' and 'max_frames', "
                                 f"got {unknown}")
            return TemplateRecognizer(self, **kwargs)
        if law != "shape":
            raise ValueError(f"law must be 'shape' or 'lgssm', got {law!r}")
        unknown = sorted(set(kwargs) - {"coarsening"})
        if unknown:
            raise ValueError(f"law='shape' takes only the option 'coarsening', got {unknown}")
        from balero.learn.shape_recognizer import ShapeRecognizer

        return ShapeRecognizer(self, **kwargs)

    def shape_law(self):
        """The templates' shape laws (:class:`~balero.learn.shape_law.ShapeLaw`, docs/math.md §18), built from the
        training recordings' shape data and their templates at the current cut.

        Raises:
            ValueError: for a model saved without shape data (before balero kept it): refit it.
        """
        self._check_fitted()
        data = getattr(self, "shape_data_", None)
        if data is None:
            raise ValueError("this model has no shape data (it was saved by an earlier balero): refit it to "
                             "recognise under the shape law, or use law='lgssm'")
        groups = self.template_of_[np.argmax(self.responsibilities_, axis=1)]
        # built once per fit and cut: a refit brings new shape data, a re-cut new groups
        key = (id(data), groups.tobytes(), self.template_weights_.tobytes())
        cached = getattr(self, "_shape_law_cache", None)
        if cached is None or cached[0] != key:
            # the factor analyser's own seed: the model's integer random_state, else 0 (it is deterministic given it)
            seed = int(self.random_state) if isinstance(self.random_state, numbers.Integral) else 0
            law = shape_law(data, groups, self.n_templates_, random_state=seed, weights=self.template_weights_)
            self._shape_law_cache = (key, law)
        return self._shape_law_cache[1]

    def recognize_proba(self, sequences, ended: bool = True) -> np.ndarray:
        """(N, n_templates_) the posterior over templates of each recording under the shape laws (docs/math.md
        §18.3).

        Args:
            sequences: recordings (or prefixes of them) in recorded units, as for :meth:`predict_proba`.
            ended: True: each recording is a whole movement (its duration is its length); False: each is a
                movement in progress, whose duration is at least its length and otherwise unknown (what the
                streaming recogniser's posterior is after the same frames).
        """
        from balero.learn import shape_law as sl

        law = self.shape_law()
        seqs = validate_sequences(sequences, obs_dim=law.obs_dim, min_length=2 if ended else 1)
        out = np.zeros((len(seqs), law.n_templates))
        for i, seq in enumerate(seqs):
            Z = (seq - law.mean) / law.scale
            if ended:
                ll = sl.ended_loglik(law, Z)
            else:
                ll = sl.template_loglik(law, sl.prefix_stats(law, Z))[0]
            out[i] = sl.posterior(law, ll)
        return out

    def fit_predict(self, sequences) -> np.ndarray:
        """Fit, then :meth:`predict` the same sequences (equal to ``fit(X).predict(X)`` by construction)."""
        return self.fit(sequences).predict(sequences)

    # -- templates: groups of components (docs/math.md §16) ------------------------------------------------------

    def _to_templates(self, P) -> np.ndarray:
        """(N, n_templates_) the per-component columns of P (N, n_components_) summed within each template."""
        out = np.zeros((P.shape[0], self.n_templates_))
        np.add.at(out.T, self.template_of_, P.T)
        return out

    def _build_templates(self, selected: RestartState, final: RestartState, data, order, request):
        """Build the merge tree over the components (from the kept restart's state before the free-mu_t refinement,
        ``selected``) and cut it as ``request`` (:func:`~balero.learn.settings.template_request`) says."""
        rule, exact, bounds = request
        K = self.n_components_
        if rule == "components":
            tree = identity_tree(K)
        else:
            inv = np.empty_like(order)
            inv[order] = np.arange(order.size)
            # the refinement may only have pruned: find each final component among the selection state's
            cols = [int(np.flatnonzero(np.asarray(selected.components) == c)[0]) for c in self.active_components_]
            L = np.asarray(selected.L)[:, cols][inv]
            labels = np.argmax(np.asarray(selected.r)[:, cols][inv], axis=1)
            lengths = data.lengths[inv]
            shapes = movement_features([data.v[: data.lengths[j], j] for j in inv])
            means, ss = movement_summaries(shapes, labels, K)
            tree = merge_tree_from_summaries(L, lengths, data.v.shape[2], self.weights_, labels, means, ss)
            # what the tree was built from, in the form benchmarks/template_rule.py stores (not saved with the model)
            self._template_inputs = dict(L=L, frames=lengths, obs_dim=data.v.shape[2], weights=self.weights_.copy(),
                                         labels=labels, means=means, sums_of_squares=ss)
        self.template_tree_ = tree
        if exact is not None and exact > K:
            raise ValueError(
                f"n_templates={exact} is more than the {K} components the bound kept; the components are not split "
                "further: ask for at most {K} templates, or fit with a larger n_components".replace("{K}", str(K)))
        self._set_templates(exact if exact is not None else automatic_n_templates(tree, bounds))

    def _set_templates(self, n_templates: int):
        """Cut the merge tree into ``n_templates`` templates, numbered by decreasing weight."""
        groups = cut_at(self.template_tree_, int(n_templates))
        mass = np.bincount(groups, weights=self.weights_, minlength=int(n_templates))
        rank = np.empty(int(n_templates), dtype=np.int64)
        rank[np.argsort(-mass, kind="stable")] = np.arange(int(n_templates))
        self.template_of_ = rank[groups]
        self.n_templates_ = int(n_templates)
        self.template_weights_ = np.sort(mass)[::-1].copy()
        self.template_n_timesteps_ = np.array([self._template_length(t) for t in range(self.n_templates_)])

    def _template_length(self, t) -> int:
        """Frames a movement of template t is played over by default: its heaviest component's ``n_timesteps_``
        with ``time_base="phase"`` (that component's nominal duration), its longest member's with ``"time"``."""
        comps = self.template_components(t)
        if self.duration_law_ is not None:
            return int(self.n_timesteps_[comps[0]])
        return int(np.max(self.n_timesteps_[comps]))

    def template_components(self, template) -> np.ndarray:
        """The components of one template, heaviest first."""
        self._check_fitted()
        t = component_index(template, self.n_templates_, "template")
        comps = np.flatnonzero(self.template_of_ == t)
        return comps[np.argsort(-self.weights_[comps], kind="stable")]

    def recut(self, n_templates):
        """Re-cut the fitted merge tree into ``n_templates`` templates, without refitting; returns self.

        Args:
            n_templates: an int in 1..n_components_, or None for the automatic cut.

        Raises:
            ValueError: on another number, or for a model whose templates are its components
                (``template_rule="components"``).
        """
        self._check_fitted()
        if n_templates is None:
            self._set_templates(automatic_n_templates(self.template_tree_))
            return self
        K = self.n_components_
        if isinstance(n_templates, bool) or not isinstance(n_templates, numbers.Integral) or not 1 <= n_templates <= K:
            raise ValueError(f"n_templates must be an integer in 1..{K} (the fitted components), got {n_templates!r}")
        if not self.template_tree_.grouped and n_templates != K:
            raise ValueError("this model's templates are its components (template_rule='components' or a model saved "
                             "before templates existed): it has no merge tree to re-cut")
        self._set_templates(int(n_templates))
        return self

    # -- generation ----------------------------------------------------------------------------------------------

    def _noise_covariances(self, k):
        """Diagonal noise variances from the modes of the Gamma posteriors (docs/math.md §10), mean if shape <= 1."""

        def var(a, b):
            return np.where(a > 1.0, b / np.maximum(a - 1.0, 1e-300), b / a)

        p = self.post_
        return var(p.a_H[k], p.b_H[k]), var(p.a_V[k], p.b_V[k]), var(p.a_1[k], p.b_1[k])

    def generative_parameters(self, component, n_timesteps=None):
        """The generative LGSSM of one component as the paper samples from it (docs/math.md §10), in standardised
        units, for a movement played over ``n_timesteps`` frames (default the component's ``n_timesteps_``).

        Returns:
            dict with ``A`` (H, H), ``B`` (V, H), ``mu`` (T_mu, H) (mu_t, zero rows where mu_mode="zero"),
            ``m1`` (H,) the initial-state mean, the diagonal variances ``var_1`` (H,), ``var_H`` (H,), ``var_V``
            (V,) (modes of their Gamma posteriors), and ``scale`` (V,), ``mean`` (V,): a standardised observation
            v maps to recorded units as ``v * scale + mean`` (with ``velocity_columns`` in phase, for the movement
            played over ``n_timesteps``); ``time_map``: None for time-indexed components, else the
            (n_timesteps, phase_frames) matrix that plays the rollout's phase frames back in time (:meth:`time_map`).

        Raises:
            ValueError: on a bad component.
        """
        self._check_fitted()
        k = component_index(component, self.n_components_)
        T = int(self.n_timesteps_[k]) if n_timesteps is None else as_int("n_timesteps", n_timesteps, 1)
        var_H, var_V, var_1 = self._noise_covariances(k)
        scale, mean = self._played_units(T)
        return {"A": self.post_.A[k], "B": self.post_.B[k], "mu": self.hyper_.mu[k], "m1": self.post_.m1[k],
                "var_1": np.broadcast_to(var_1, self.post_.m1[k].shape).copy(),
                "var_H": np.broadcast_to(var_H, self.post_.m1[k].shape).copy(),
                "var_V": np.broadcast_to(var_V, self.mean_.shape).copy(), "scale": scale, "mean": mean,
                "time_map": self.time_map(k, T)}

    def sample(self, n_samples=1, component=None, n_timesteps=None, random_state=None, noise=True,
               observation_noise=None, template=None):
        """Generate trajectories from the templates (docs/math.md §10), in the original units.

        A template is a mixture of its components by weight (docs/math.md §16): each movement of a template is one of
        its components' movements, the component drawn by weight.

        Args:
            n_samples: number of trajectories.
            component: a component index in 0..n_components_-1: every movement from that component. Give at most
                one of ``component`` and ``template``; with neither, templates are drawn by ``template_weights_``.
            n_timesteps: length; None plays a template's movements over its ``template_n_timesteps_`` (a component's
                over its ``n_timesteps_``). Beyond the training length mu_t = 0 (with a warning).
            random_state: None, int or Generator for the draws.
            noise: False gives noise-free movements (h_1 = mean, no hidden nor observation noise; for a template of
                several components, the component is still drawn).
            observation_noise: with ``noise``, whether to add the observation noise eta^v too; None follows
                ``noise`` (the paper's generation). False draws the movement itself, B h_t with h_1 and eta^h
                sampled, without the part of the data the model explains as measurement noise: what a robot
                should be commanded to execute.
            template: a template index in 0..n_templates_-1: every movement from that template.

        Returns:
            (X (n_samples, n_timesteps, obs_dim), y (n_samples,)): y the template of each movement, or its component
            when ``component`` was given.

        Raises:
            ValueError: on a bad component or template, size or length (or lengths that differ between drawn
                templates when ``n_timesteps`` is None), or both ``component`` and ``template``.
        """
        self._check_fitted()
        n_samples = as_int("n_samples", n_samples, 1)
        check_sample_request(n_samples, 1, self.mean_.size)
        rng = np.random.default_rng(random_state)
        add_observation_noise = bool(noise) if observation_noise is None else bool(noise) and bool(observation_noise)
        if component is not None and template is not None:
            raise ValueError("give a component or a template, not both")
        if component is not None:
            comps = np.full(n_samples, component_index(component, self.n_components_))
            y, lengths = comps, self.n_timesteps_[comps]
        else:
            if template is None:
                y = rng.choice(self.n_templates_, size=n_samples, p=self.template_weights_)
            else:
                y = np.full(n_samples, component_index(template, self.n_templates_, "template"))
            comps = np.array([self._draw_component(t, rng) for t in y], dtype=np.int64)
            lengths = self.template_n_timesteps_[y]
        if n_timesteps is None:
            if np.any(lengths != lengths[0]):
                raise ValueError("the drawn templates have different training lengths: pass n_timesteps")
            T = int(lengths[0])
        else:
            T = as_int("n_timesteps", n_timesteps, 1)
        check_sample_request(n_samples, T, self.mean_.size)
        T_mu = self.hyper_.mu.shape[1]
        frames = phase_grid(self)
        if frames is None and T > T_mu:
            warnings.warn(
                f"n_timesteps={T} exceeds the training length {T_mu}: mu_t = 0 beyond it", UserWarning, stacklevel=2
            )
        X = np.stack([self._draw(k, T if frames is None else frames, rng, noise, add_observation_noise) for k in comps])
        if frames is not None:  # docs/math.md §15: a phase trajectory, played back over T frames
            X = resampling_matrix(frames, T) @ X
        scale, mean = self._played_units(T)
        return X * scale + mean, y

    def _draw_component(self, template, rng) -> int:
        """One component of ``template``, drawn by weight (no draw for a template of one component, so that such a
        template samples exactly as its component does)."""
        comps = self.template_components(template)
        if comps.size == 1:
            return int(comps[0])
        w = self.weights_[comps]
        return int(rng.choice(comps, p=w / w.sum()))

    def _draw(self, k, T, rng, noise, add_observation_noise):
        """One rollout of template k over T steps of its own index (standardised units)."""
        H, V = self.post_.m1.shape[1], self.mean_.size
        var_H, var_V, var_1 = self._noise_covariances(k)
        # the draws in the order of the recursion: h_1, then per step eta^h_t (t >= 1) and eta^v_t
        h1 = self.post_.m1[k].copy()
        eta_h = np.zeros((T, H)) if noise else None
        eta_v = np.zeros((T, V))
        if noise:
            h1 = h1 + np.sqrt(var_1) * rng.standard_normal(H)
        for t in range(T):
            if t > 0 and noise:
                eta_h[t] = np.sqrt(var_H) * rng.standard_normal(H)
            if add_observation_noise:
                eta_v[t] = np.sqrt(var_V) * rng.standard_normal(V)
        X = rollout(self.post_.A[k], self.post_.B[k], self.hyper_.mu[k], h1, T, eta_h)
        return X + eta_v if add_observation_noise else X

    def time_map(self, component, n_timesteps=None) -> np.ndarray | None:
        """The (n_timesteps, phase_frames) linear map from a template's phase trajectory to the movement played
        over ``n_timesteps`` frames (default its ``n_timesteps_``), or None for time-indexed templates."""
        self._check_fitted()
        frames = phase_grid(self)
        if frames is None:
            return None
        k = component_index(component, self.n_components_)
        T = int(self.n_timesteps_[k]) if n_timesteps is None else as_int("n_timesteps", n_timesteps, 1)
        return resampling_matrix(frames, T)

    def sample_durations(self, n_samples=1, component=0, random_state=None) -> np.ndarray:
        """Durations in frames drawn from a template's duration law (``time_base="phase"``), for
        ``sample(n_timesteps=...)``: movements that vary in tempo as the template's members did."""
        self._check_fitted()
        if self.duration_law_ is None:
            raise ValueError("sample_durations needs a model fitted with time_base='phase'")
        k = component_index(component, self.n_components_)
        n_samples = as_int("n_samples", n_samples, 1)
        return self.duration_law_.sample(np.full(n_samples, k), np.random.default_rng(random_state))

    # -- persistence ---------------------------------------------------------------------------------------------

    def save(self, path):
        """Write the fitted model to ``path`` (npz + JSON metadata; see :mod:`balero.learn.persistence`)."""
        from balero.learn.persistence import save_mixture

        save_mixture(self, path)

    @classmethod
    def load(cls, path) -> "BayesianLGSSMMixture":
        """Read a model written by :meth:`save`; refuses corrupt, truncated or wrong-version files."""
        from balero.learn.persistence import load_mixture

        return load_mixture(cls, path)
