//! The in-process driver over the one core.

use a3c::local::Event;
use a3c::{train_local, LocalOutcome};
use run_config::RunConfig;
use runs::MetricLine;

/// A small run: narrow networks, a short cycle, judged now and then.
fn small(workers: usize, episodes: u64) -> RunConfig {
    let mut c = RunConfig::default();
    c.run.name = "local".into();
    c.agent.hidden = vec![32, 16];
    c.train.workers = workers;
    c.train.walkers_per_worker = 1;
    c.train.episodes = episodes;
    c.train.judge_every = 10;
    c.train.judge_steps = 200;
    c.train.stop_when_solved = false;
    c
}

/// The run's metric lines, with the wall-clock field zeroed.
fn run(cfg: &RunConfig) -> (LocalOutcome, Vec<MetricLine>) {
    let mut lines = Vec::new();
    let out = train_local(cfg, |e| {
        if let Event::Episode(l) = e {
            lines.push(MetricLine {
                t: 0.0,
                ..l.clone()
            });
        }
    })
    .unwrap();
    (out, lines)
}

#[test]
fn a_seed_gives_the_same_run_twice_and_another_seed_another() {
    let cfg = small(3, 40);
    let (a, la) = run(&cfg);
    let (b, lb) = run(&cfg);
    assert_eq!(la.len(), 40);
    assert_eq!(la, lb);
    assert_eq!(a.server.weights(), b.server.weights());
    assert_eq!(a.judgements, b.judgements);
    // every worker took part, named as `biped train` names its processes
    for w in ["w0", "w1", "w2"] {
        assert!(la.iter().any(|l| l.worker == w), "{w} ran no episode");
    }
    let mut other = cfg.clone();
    other.run.seed += 1;
    let (c, lc) = run(&other);
    assert_ne!(la, lc);
    assert_ne!(a.server.weights(), c.server.weights());
}

#[test]
fn the_policy_lag_and_the_staleness_bound_shape_the_run() {
    // one worker in lock step: every gradient on the newest weights
    let mut cfg = small(1, 30);
    let (mut out, _) = run(&cfg);
    assert_eq!(out.server.progress(false).staleness_max, 0);
    // lag 2: round r on the weights after round r − 2, one version behind
    cfg.train.max_policy_lag = 2;
    let (mut out, _) = run(&cfg);
    assert_eq!(out.server.progress(false).staleness_max, 1);
    // three workers in lock step: two others' gradients land in between
    let mut cfg = small(3, 30);
    let (mut out, _) = run(&cfg);
    assert_eq!(out.server.progress(false).staleness_max, 2);
    assert_eq!(out.summary.rejected.stale, 0);
    // a staleness bound of 1 drops those, counted
    cfg.train.max_staleness = 1;
    let (mut out, _) = run(&cfg);
    assert!(out.summary.rejected.stale > 0, "{:?}", out.summary.rejected);
    assert!(out.server.progress(false).staleness_max <= 1);
}

#[test]
fn walkers_per_worker_and_apply_sum_take_one_step_per_round() {
    let mut cfg = small(1, 30);
    cfg.train.walkers_per_worker = 2;
    cfg.train.walker_gradients = run_config::WalkerGradients::Each;
    let (each, _) = run(&cfg);
    // two gradients a round, each its own step
    assert_eq!(each.server.applied()["w0"], each.summary.version);
    assert_eq!(each.summary.version % 2, 0);
    cfg.train.apply = run_config::ApplyMode::Sum;
    let (sum, _) = run(&cfg);
    // both counted, one optimizer step with their sum
    assert_eq!(sum.server.applied()["w0"], 2 * sum.summary.version);
    cfg.train.walker_gradients = run_config::WalkerGradients::Sum;
    let (joint, _) = run(&cfg);
    assert_eq!(joint.server.applied()["w0"], joint.summary.version);
}

#[test]
fn the_sync_timeout_changes_nothing_in_process_and_too_many_awaited_workers_are_refused() {
    let mut cfg = small(2, 20);
    cfg.train.sync_timeout_ms = 0;
    let (_, a) = run(&cfg);
    cfg.train.sync_timeout_ms = 60_000;
    let (_, b) = run(&cfg);
    assert_eq!(a, b);
    cfg.train.wait_for_workers = 3;
    let e = train_local(&cfg, |_| {}).unwrap_err().to_string();
    assert!(e.contains("train.wait_for_workers"), "{e}");
}

/// The events of a run: progress messages (and whether the last was
/// `done`), checkpoints' (version, episodes), judged episodes.
fn events(cfg: &RunConfig) -> (usize, bool, Vec<(u64, u64)>, Vec<u64>, f64) {
    let (mut progress, mut checkpoints, mut judged) = (0, Vec::new(), Vec::new());
    let mut last_done = false;
    let out = train_local(cfg, |e| match e {
        Event::Progress(p) => {
            progress += 1;
            last_done = p.done;
        }
        Event::Checkpoint(ck) => checkpoints.push((ck.version, ck.episodes)),
        Event::Judged(l) => judged.push(l.episode),
        Event::Episode(_) => {}
    })
    .unwrap();
    (progress, last_done, checkpoints, judged, out.summary.wall_s)
}

#[test]
fn progress_checkpoints_and_judgements_come_on_their_schedules() {
    let mut cfg = small(2, 40);
    // the slowest schedules: one progress message, the last, and no
    // checkpoint within a run of seconds
    cfg.train.progress_hz = 0.01;
    cfg.train.checkpoint_every_s = 86_400.0;
    let (progress, done, checkpoints, judged, _) = events(&cfg);
    assert_eq!((progress, done), (1, true));
    assert!(checkpoints.is_empty(), "{checkpoints:?}");
    // every 10 episodes, the last one at the end
    assert_eq!(judged, vec![10, 20, 30, 40]);
    // the fastest: never more often than their period, in order
    cfg.train.progress_hz = 100.0;
    cfg.train.checkpoint_every_s = 0.01;
    cfg.train.episodes = 200;
    let (progress, done, checkpoints, _, wall_s) = events(&cfg);
    assert!(done);
    let most = (wall_s / 0.01).floor() as usize + 1;
    assert!(
        progress <= most + 1,
        "{progress} progress messages in {wall_s} s"
    );
    assert!(
        checkpoints.len() <= most,
        "{} checkpoints in {wall_s} s",
        checkpoints.len()
    );
    assert!(
        checkpoints.windows(2).all(|w| w[0] <= w[1]),
        "{checkpoints:?}"
    );
    assert!(checkpoints.iter().all(|&(_, e)| e <= 200));
}

#[test]
fn the_default_robot_learns_a_policy_that_walks_5500_steps() {
    let mut cfg = RunConfig::default();
    cfg.run.seed = 3;
    cfg.train.workers = 2;
    cfg.train.episodes = 800;
    let (out, _) = run(&cfg);
    let solved = out
        .summary
        .solved_at
        .expect("a judged policy walked 5,500 steps");
    eprintln!(
        "solved after {solved} episodes, {} updates, {} steps",
        out.summary.version, out.summary.steps
    );
    // judged synchronously and stopped there: the weights that walked hold
    // every step the run learnt from
    assert!(out.summary.steps > 0);
    assert_eq!(out.summary.solved_env_steps, Some(out.summary.steps));
    // judged independently: the deterministic run of the model
    let s = &out.server;
    let model = agent::Policy::new(&cfg.agent, &cfg.walker, cfg.run.seed).unwrap();
    model
        .net
        .set_weights(s.record().model_weights(s.weights()))
        .unwrap();
    let r = agent::evaluate(&model, &cfg.walker, 1.25, 5500, 0, None).unwrap();
    assert_eq!(r.steps_walked, 5500, "fell: {:?}", r.fell);
    // the untrained network does not walk: the assertion is not vacuous
    let fresh = agent::Policy::new(&cfg.agent, &cfg.walker, 3).unwrap();
    let r0 = agent::evaluate(&fresh, &cfg.walker, 1.25, 5500, 0, None).unwrap();
    assert!(
        r0.steps_walked < 100,
        "untrained policy walked {}",
        r0.steps_walked
    );
}
