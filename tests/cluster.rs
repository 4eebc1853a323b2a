//! The end-to-end tests: training to a walking model, a worker killed with
//! SIGKILL, the server killed and resumed, garbage on every key, a watcher
//! attached mid-run, and TLS with passwords. Every wait is bounded: a
//! timeout fails the test with the processes' logs.

use std::fs;
use std::process::Command;
use std::time::Duration;

use serde_json::Value;

use crate::util::*;

#[test]
fn three_workers_train_s4_to_a_model_that_walks_5500_steps() {
    // the run starts once all three workers are alive
    // (train.wait_for_workers), so that each takes part whatever the
    // trainer's speed (the servo robot can be solved in 20 episodes, and a
    // run without the wait counted 300 episodes in 0.26 s before its third
    // worker connected); not stop_when_solved: 2,000 episodes, most of them
    // walking to the target, end in a budget that every worker is told of
    let mut c = Cluster::new("episodes = 2000\nstop_when_solved = false\nwait_for_workers = 3");
    c.server();
    for i in 0..3 {
        c.worker(&format!("w{i}"));
    }
    let s = c.wait_summary(240);
    assert!(s.completed, "{s:?}");
    assert!(s.solved_at.is_some(), "{s:?}");
    assert_eq!(s.rejected.malformed, 0);
    // the env steps of the weights that first walked: the first walking
    // judgement's, and fewer than the run's (it trained on to its budget)
    let judged = c.dir().read_judged().unwrap().unwrap_or_default();
    let first = judged
        .iter()
        .find(|j| j.steps >= 5500)
        .unwrap_or_else(|| panic!("no walking judgement in {judged:?}"));
    assert_eq!(s.solved_env_steps, Some(first.env_steps), "{s:?}");
    assert!(first.env_steps > 0 && first.env_steps < s.steps, "{s:?}");
    // every worker reported episodes
    let reported: Vec<&String> = s.worker_dropped.keys().collect();
    assert_eq!(reported, ["w0", "w1", "w2"], "{s:?}");
    let e = c.eval_model(5500);
    assert_eq!(e["steps_walked"], 5500, "{e}");
    // the TensorBoard curves hold every counted episode and the ticks
    let scalars = runs::tensorboard::read_dir(c.dir().path()).unwrap();
    let metrics = c.dir().read_metrics().unwrap();
    let rewards: Vec<(i64, f32)> = scalars
        .iter()
        .filter(|(_, tag, _)| tag == "episode/reward")
        .map(|(step, _, v)| (*step, *v))
        .collect();
    let expected: Vec<(i64, f32)> = metrics
        .iter()
        .map(|m| (m.episode as i64, m.reward as f32))
        .collect();
    assert_eq!(rewards, expected);
    let tags: std::collections::BTreeSet<&str> =
        scalars.iter().map(|(_, t, _)| t.as_str()).collect();
    for tag in [
        "episode/steps",
        "train/updates_per_s",
        "train/env_steps_per_s",
        "train/staleness",
        "judge/steps",
        "judge/last_steps",
        "policy/sigma_vp",
        "policy/sigma_vk",
        "loss/policy",
        "loss/critic",
        "loss/entropy",
    ] {
        assert!(tags.contains(tag), "no {tag} in {tags:?}");
    }
    // s4 has no Sa: no σ of it
    assert!(!tags.contains("policy/sigma_sa"));
    assert!(scalars
        .iter()
        .any(|(_, t, v)| t == "train/env_steps_per_s" && *v > 0.0));
    // the workers were told to stop and exit by themselves
    for i in 1..c.procs.len() {
        let stopped = c.procs[i].wait_or_kill(Duration::from_secs(20));
        assert!(
            stopped,
            "worker {} did not stop\n{}",
            c.procs[i].name,
            c.logs()
        );
    }
}

#[test]
fn one_worker_in_lock_step_writes_the_metrics_of_the_in_process_driver() {
    // 1 worker × 1 walker, max_policy_lag = 1: the worker computes each
    // round on the weights that include its previous one, and sends the
    // round's episode reports before its gradient, so that the server
    // counts each at the same version whatever the timing; a sync timeout
    // that never expires (zenoh's timing then cannot move a round onto
    // other weights)
    let mut c = Cluster::new(
        "episodes = 150\nworkers = 1\nwalkers_per_worker = 1\nmax_policy_lag = 1\nsync_timeout_ms = 600000\nstop_when_solved = false\nwait_for_workers = 1",
    );
    c.server();
    c.worker("w0");
    let s = c.wait_summary(240);
    assert!(s.completed, "{s:?}");
    let cfg = c.dir().read_config().unwrap();
    let served = c.dir().read_metrics().unwrap();
    let mut local = Vec::new();
    let out = a3c::train_local(&cfg, |e| {
        if let a3c::local::Event::Episode(l) = e {
            local.push(l.clone());
        }
    })
    .unwrap();
    // every field but the wall clock (`t`, seconds since the server
    // started), bit for bit: f64 compared by its bits
    let fields = |v: &[runs::MetricLine]| {
        v.iter()
            .map(|l| {
                (
                    l.episode,
                    l.worker.clone(),
                    l.reward.to_bits(),
                    l.steps,
                    l.end,
                    l.mean_step_time.to_bits(),
                    l.version,
                    l.period,
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(served.len(), 150);
    let (a, b) = (fields(&served), fields(&local));
    if let Some(i) = (0..a.len().max(b.len())).find(|&i| a.get(i) != b.get(i)) {
        panic!(
            "line {} differs: served {:?}, in process {:?}",
            i + 1,
            a.get(i),
            b.get(i)
        );
    }
    // the learner moved: the lines are not those of a run that learnt
    // nothing (each version is a gradient applied)
    assert!(served.last().unwrap().version > 100, "{:?}", served.last());
    assert_eq!(out.summary.episodes, s.episodes);
}

#[test]
fn a_run_waiting_for_its_workers_sends_no_weights_until_they_are_alive() {
    let mut c =
        Cluster::new("episodes = 100000000\nstop_when_solved = false\nwait_for_workers = 2");
    let server = c.server();
    c.worker("w0");
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        wait_alive(&session, &run, "worker", 1, 60).await;
        // a second of the server's progress with one worker: no weights
        // answered, nothing applied, no episode counted
        let sub = progress_subscriber(&session, &run).await;
        let p0 = progress_on(&sub, &run, 60, "the server sees w0", |p| {
            p.workers_alive == 1
        })
        .await;
        progress_on(&sub, &run, 30, "a second with one worker", |p| {
            assert_eq!((p.version, p.episodes), (0, 0), "started early: {p:?}");
            p.elapsed_s >= p0.elapsed_s + 1.0
        })
        .await;
        let replies = session
            .get(proto::keys::weights(&run))
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        // the query is answered with why there are no weights yet
        let reply = replies
            .recv_async()
            .await
            .expect("the server answers the query before the run starts");
        let why = match reply.result() {
            Ok(_) => panic!("the weights were answered before the run started"),
            Err(e) => String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
        };
        assert!(
            why.contains("waiting for 2 workers") && why.contains("1 alive"),
            "{why}"
        );
        session.close().await.unwrap();
    });
    assert_eq!(c.episodes(), 0);
    // a worker alive beside a live server without weights says so after
    // 5 s, with the server's answer
    let w0 = 1;
    c.wait_for("w0 to say it has no weights, and why", 30, || {
        let log = fs::read_to_string(&c.procs[w0].log).unwrap_or_default();
        log.lines()
            .any(|l| {
                l.contains("WARN")
                    && l.contains("no weights from the live server")
                    && l.contains("waiting for 2 workers")
            })
            .then_some(())
    });
    // the second worker starts the run
    c.worker("w1");
    c.wait_episodes(20, 120);
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(!s.completed && s.episodes >= 20, "{s:?}");
}

#[test]
fn a_worker_killed_with_sigkill_does_not_stop_training() {
    // a run that cannot end by itself: the test stops it
    let mut c = Cluster::new(ENDLESS);
    let server = c.server();
    let victim = c.worker("w0");
    c.worker("w1");
    c.worker("w2");
    c.wait_episodes(60, 120);
    c.kill9(victim);
    let at_kill = c.episodes();
    // the others train on: 100 more episodes, from w1 and w2
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    let p = rt.block_on(async {
        let session = client(&endpoint, None).await;
        let sub = progress_subscriber(&session, &run).await;
        let gone = progress_on(&sub, &run, 60, "the server sees w0 gone", |p| {
            p.workers_alive == 2
        })
        .await;
        let g = |p: &proto::Progress, w: &str| p.gradients.get(w).copied().unwrap_or(0);
        let p = progress_on(&sub, &run, 120, "w1 and w2 train on", |p| {
            p.episodes >= at_kill + 100
                && g(p, "w1") > g(&gone, "w1")
                && g(p, "w2") > g(&gone, "w2")
        })
        .await;
        session.close().await.unwrap();
        p
    });
    assert!(p.workers_alive == 2, "{p:?}");
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(!s.completed && s.episodes >= at_kill + 100, "{s:?}");
    assert_eq!(c.episode_numbers(), (1..=s.episodes).collect::<Vec<_>>());
}

#[test]
fn the_param_server_killed_and_restarted_resumes_from_its_checkpoint() {
    // a run that cannot end by itself: the test stops it
    let (mut c, server) = Cluster::serving(ENDLESS, 2);
    c.wait_for("80 episodes and a checkpoint", 120, || {
        (c.episodes() >= 80)
            .then(|| c.newest_checkpoint())
            .flatten()
            .filter(|(_, e)| *e > 0)
    });
    c.kill9(server);
    let (version, episodes) = c
        .newest_checkpoint()
        .expect("a checkpoint survives SIGKILL");
    assert!(version > 0 && episodes > 0);
    let server = c.server();
    // the workers reconnect to the new server, which counts on from the
    // checkpoint (the only server alive: every progress message is its)
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        progress_until(
            &session,
            &run,
            120,
            "100 episodes past the checkpoint",
            |p| p.episodes >= episodes + 100 && p.version > version,
        )
        .await;
        session.close().await.unwrap();
    });
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(!s.completed, "{s:?}");
    assert_eq!(s.resumed_from, Some((version, episodes)), "{s:?}");
    assert!(s.episodes >= episodes + 100, "{s:?}");
    // the workers reconnected: gradients were applied after the restart
    assert!(s.version > version, "{s:?}");
    assert_eq!(
        c.episode_numbers(),
        (1..=s.episodes).collect::<Vec<_>>(),
        "episode numbers continue without gaps or repeats"
    );
}

#[test]
fn a_server_killed_before_its_first_checkpoint_restarts_the_numbering_consistently() {
    // no periodic checkpoint within the test, and a run that cannot end by
    // itself: the only checkpoint is the one the test's stop writes
    let mut c =
        Cluster::new("episodes = 100000000\nstop_when_solved = false\ncheckpoint_every_s = 3600");
    let server = c.server();
    c.worker("w0");
    c.wait_episodes(30, 120);
    c.kill9(server);
    assert_eq!(c.newest_checkpoint(), None, "killed before any checkpoint");
    let before = c.episodes();
    assert!(before >= 30);
    let server = c.server();
    let rt = process::runtime().unwrap();
    let (endpoint, run) = (c.endpoint(), c.run.clone());
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        progress_until(&session, &run, 120, "30 episodes after the restart", |p| {
            p.episodes >= 30
        })
        .await;
        session.close().await.unwrap();
    });
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(!s.completed, "{s:?}");
    assert_eq!(s.resumed_from, None, "{s:?}");
    let numbers = c.episode_numbers();
    // the lines of the lost weights are gone: 1..=N once each, not
    // 1..=before followed by 1..=N
    assert_eq!(
        numbers,
        (1..=s.episodes).collect::<Vec<_>>(),
        "{before} lines before the kill"
    );
    let judged = c.dir().read_judged().unwrap().unwrap_or_default();
    assert!(
        judged.windows(2).all(|w| w[0].episode < w[1].episode),
        "judgements in order, none repeated: {:?}",
        judged.iter().map(|j| j.episode).collect::<Vec<_>>()
    );
}

#[test]
fn a_second_server_or_train_on_a_running_run_is_refused_and_touches_nothing() {
    let (mut c, server) = Cluster::serving(ENDLESS, 1);
    c.wait_episodes(20, 120);
    let config = fs::read(c.dir().config_path()).unwrap();
    let dir = c.dir().path().display().to_string();
    let other = cluster::free_port().unwrap();
    let listen = format!("tcp/127.0.0.1:{other}");
    // the same run directory, another port
    let out = biped_output(&["param-server", "--run-dir", &dir, "--listen", &listen]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("already running") && err.contains("server.lock"),
        "{err}"
    );
    // started from the run's own config (which names this run directory):
    // refused before config.toml is rewritten
    let cfg = c.tmp().join("copy.toml");
    fs::write(&cfg, &config).unwrap();
    let cfg = cfg.display().to_string();
    for args in [
        vec!["param-server", "--config", &cfg, "--listen", &listen],
        vec!["train", "--config", &cfg],
    ] {
        let out = biped_output(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("already running"), "{args:?}: {err}");
    }
    assert_eq!(fs::read(c.dir().config_path()).unwrap(), config);
    // and the first server goes on with its numbering intact
    let n = c.episodes();
    c.wait_episodes(n + 10, 120);
    assert!(c.procs[server].running());
    let numbers = c.episode_numbers();
    assert_eq!(numbers, (1..=numbers.len() as u64).collect::<Vec<_>>());
}

#[test]
fn garbage_foreign_and_nan_messages_are_rejected_and_counted() {
    // the bad messages go first, before any worker starts, so that they are
    // all processed; a run that cannot end by itself (the test stops it)
    // leaves time for the forgeries aimed at the workers
    let mut c = Cluster::new(ENDLESS);
    let server = c.server();
    let n = default_params();
    let run = c.run.clone();
    let me = proto::Envelope {
        run: run.clone(),
        sender: "evil".into(),
    };
    let good = |grad: Vec<f32>| proto::Gradient {
        base_version: 0,
        incarnation: 0,
        seq: 1,
        steps: 10,
        period: 10,
        episode_reward: 0.0,
        losses: Default::default(),
        grad,
        wants_weights: false,
    };
    let mut nan = vec![0.0f32; n];
    nan[5] = f32::NAN;
    let mut wrong_version = proto::encode_gradient(&me, &good(vec![0.0; n]));
    wrong_version[4] = 77;
    let foreign = proto::encode_gradient(
        &proto::Envelope {
            run: "someone-else".into(),
            sender: "evil".into(),
        },
        &good(vec![0.0; n]),
    );
    let messages: Vec<(String, Vec<u8>)> = vec![
        (proto::keys::grad(&run, "evil"), b"\x00\x01garbage".to_vec()),
        (proto::keys::grad(&run, "evil"), foreign),
        (
            proto::keys::grad(&run, "evil"),
            proto::encode_gradient(&me, &good(nan)),
        ),
        (
            proto::keys::grad(&run, "evil"),
            proto::encode_gradient(&me, &good(vec![0.0; n - 1])),
        ),
        (proto::keys::grad(&run, "evil"), wrong_version),
        (
            proto::keys::episode(&run, "evil"),
            b"{\"magic\":\"BA3C\",\"protocol\":1}".to_vec(),
        ),
        // truncated: a valid gradient cut in the middle of its vector
        (proto::keys::grad(&run, "evil"), {
            let g = proto::encode_gradient(&me, &good(vec![0.0; n]));
            g[..g.len() / 2].to_vec()
        }),
        // oversized: a byte longer than any gradient of this run can be,
        // refused by size before it is copied or decoded
        (
            proto::keys::grad(&run, "evil"),
            vec![0u8; proto::max_binary_len(n) + 1],
        ),
        // a valid gradient on a 40,000-character worker id (measured once
        // to make every later weights message undecodable at the workers)
        (
            proto::keys::grad(&run, &"x".repeat(40_000)),
            proto::encode_gradient(&me, &good(vec![0.0; n])),
        ),
        // an episode report with a NaN reward
        (proto::keys::episode(&run, "evil"), {
            let rep = proto::EpisodeReport {
                index: 0,
                reward: f64::NAN,
                steps: 3,
                end: proto::EpisodeEnd::Forward,
                mean_step_time: 0.5,
                distance: 1.0,
                version: 0,
                period: 10,
                dropped: 0,
                fetches_failed: 0,
            };
            proto::encode_json(&me, &rep)
        }),
    ];
    let rt = process::runtime().unwrap();
    let endpoint = c.endpoint();
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        // wait for the server to be reachable, then publish everything once
        wait_alive(&session, &run, "server", 1, 30).await;
        put_all(&session, &messages).await;
        // a progress message counting all of them proves they were processed
        progress_until(&session, &run, 30, "rejections counted", |p| {
            p.rejected.total() >= messages.len() as u64
        })
        .await;
        // over the protocol's 64 MiB: zenoh itself drops it while
        // reassembling (its max_message_size), so the server never sees it
        // (the summary's oversized count stays 1) and the session lives on
        put_all(
            &session,
            &[(
                proto::keys::grad(&run, "evil"),
                vec![0u8; proto::MAX_MESSAGE_BYTES + 1],
            )],
        )
        .await;
        session.close().await.unwrap();
    });
    c.worker("w0");
    c.worker("w1");
    // garbage and forgeries on the keys the workers listen to, once both
    // train on the server's weights
    rt.block_on(async {
        let session = client(&endpoint, None).await;
        wait_alive(&session, &run, "worker", 2, 60).await;
        let at_forgery = progress_until(&session, &run, 60, "both workers train", |p| {
            p.gradients.contains_key("w0") && p.gradients.contains_key("w1")
        })
        .await;
        // the server's real incarnation is public: its liveliness token
        let replies = session
            .liveliness()
            .get(proto::keys::alive_all(&run, "server"))
            .await
            .unwrap();
        let token = replies.recv_async().await.expect("the server's token");
        let key = token.result().expect("a token").key_expr().to_string();
        let incarnation = proto::keys::parse_incarnation(proto::keys::last(&key)).expect("hex");
        let pin = pinning_weights(&me, incarnation, n);
        let garbage = [
            (proto::keys::weights(&run), b"\x00garbage weights".to_vec()),
            (proto::keys::weights(&run), vec![0u8; 1000]),
            (
                proto::keys::control(&run),
                b"{\"command\":\"explode\"}".to_vec(),
            ),
            // a well-formed stop from a sender that is no live server
            (
                proto::keys::control(&run),
                proto::encode_json(&me, &proto::Control::Stop),
            ),
            // the pinning attack: the live incarnation, version u64::MAX
            (proto::keys::weights(&run), pin),
        ];
        put_all(&session, &garbage).await;
        // the workers' episode reports carry their counts to the server: the
        // 2 bad weights and the 2 bad stops at least (the pinning weights
        // are refused too, unless a newer broadcast replaced them in the
        // worker's mailbox unseen); and neither worker is pinned: a pinned
        // one waits out its 1-s sync after every segment for an ack that
        // never comes, so it could not send 100 more gradients
        let g0 = |w: &str| at_forgery.gradients.get(w).copied().unwrap_or(0);
        progress_until(
            &session,
            &run,
            60,
            "the workers report their refusals and keep training",
            |p| {
                let seen = |w: &str| p.worker_dropped.get(w).copied().unwrap_or(0);
                let sent = |w: &str| p.gradients.get(w).copied().unwrap_or(0);
                ["w0", "w1"]
                    .iter()
                    .all(|w| seen(w) >= 4 && sent(w) >= g0(w) + 100)
            },
        )
        .await;
        session.close().await.unwrap();
    });
    // training is unaffected: it reaches a policy that walks
    c.wait_for("a judged policy that walks 5,500 steps", 180, || {
        c.dir()
            .read_judged()
            .ok()
            .flatten()
            .filter(|j| j.iter().any(|l| l.steps == 5500))
    });
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    assert!(!s.completed, "{s:?}");
    let r = &s.rejected;
    // malformed: the garbage, the bad report, the truncated gradient, the
    // long id, and the NaN report (JSON has no NaN: it travels as null and
    // is refused)
    assert_eq!(r.malformed, 5, "{s:?}");
    assert_eq!(r.foreign_run, 1, "{s:?}");
    assert_eq!(r.non_finite, 1, "{s:?}");
    assert_eq!(r.wrong_length, 1, "{s:?}");
    assert_eq!(r.wrong_version, 1, "{s:?}");
    assert_eq!(r.oversized, 1, "{s:?}");
    // each worker refused the 2 bad weights, the bad control message, the
    // stranger's stop (and the pinning weights, when it saw them), and said
    // so in its episode reports
    for w in ["w0", "w1"] {
        let n = s.worker_dropped.get(w).copied().unwrap_or(0);
        assert!((4..=5).contains(&n), "{w}: {s:?}");
    }
    let counted = c.dir().read_metrics().unwrap().len() as u64;
    assert_eq!(
        s.episodes, counted,
        "the bad episode report was not counted"
    );
    assert!(s.solved_at.is_some(), "{s:?}");
    let e = c.eval_model(5500);
    assert_eq!(e["steps_walked"], 5500, "training unaffected: {e}");
}

#[test]
fn a_run_that_never_ends_still_leaves_its_best_model() {
    let (mut c, _) = Cluster::serving(ENDLESS, 1);
    // the server writes the model whenever the judged policy improves, before
    // it appends the judgement
    c.wait_for("a judged policy that walks 5,500 steps", 180, || {
        c.dir()
            .read_judged()
            .ok()
            .flatten()
            .filter(|j| j.iter().any(|l| l.steps == 5500))
    });
    assert!(c.procs[0].running(), "the run is still going");
    assert!(c.summary().is_none(), "no summary: the run has not ended");
    let e = c.eval_model(5500);
    assert_eq!(e["steps_walked"], 5500, "{e}");
}

#[test]
fn watch_attached_mid_run_sees_the_servers_episode_count() {
    // a run that cannot end by itself: the test stops the server, then the
    // watcher
    let (mut c, server) = Cluster::serving(ENDLESS, 2);
    c.wait_episodes(30, 120);
    let mut watch = Command::new(biped())
        .args([
            "watch",
            "--connect",
            &c.endpoint(),
            "--run",
            &c.run,
            "--json",
        ])
        .env("RUST_BACKTRACE", "0")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("biped watch runs");
    let out = watch.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<Value>();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        for l in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(serde_json::from_str(&l).unwrap()).is_err() {
                break;
            }
        }
    });
    let next = |what: &str| {
        rx.recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("watch printed no line within 60 s: {what}"))
    };
    let first = next("the first progress");
    assert!(
        first["episodes"].as_u64().unwrap() >= 30,
        "attached mid-run: {first}"
    );
    // the episode count it shows follows the server's
    let later = loop {
        let l = next("a later progress");
        if l["episodes"].as_u64() > first["episodes"].as_u64() {
            break l;
        }
    };
    assert!(later["version"].as_u64() >= first["version"].as_u64());
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    // the server's last progress, as its summary counts it
    loop {
        let l = next("the server's last progress");
        if l["episodes"].as_u64() == Some(s.episodes) && l["version"].as_u64() == Some(s.version) {
            assert_eq!(l["done"], false, "stopped, not completed: {l}");
            break;
        }
    }
    // a watcher stops cleanly at SIGTERM
    let pid = watch.id().to_string();
    Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill runs");
    let status = watch.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut watch.stderr.take().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{status}: {err}");
    reader.join().unwrap();
}

/// The documented deployment (deploy/zenoh/: QUIC with client certificates,
/// passwords, access control by role), with the secrets made by its own
/// script: a worker with its credential trains; peers without credentials
/// (plain TCP, no client certificate, a foreign CA, a wrong password, no
/// password) cannot read the weights or get a gradient applied, even one
/// carrying the server's real incarnation; and a peer with the worker's or
/// the watcher's credential cannot do what its role may not (publish
/// weights, stop, progress, a server token; a watcher's gradient).
#[test]
fn with_tls_passwords_and_roles_each_peer_does_only_what_its_role_may() {
    roles(true, false);
}

/// The same deployment, every client (the worker that trains, the
/// strangers, the worker's and the watcher's credentials) connected to a
/// host's router (`biped router`, deploy/zenoh/router.json5) that logs in
/// to the server as the `router` role: a credential at the router can do
/// no more than at the server. The server lets the router carry a
/// worker's and a watcher's messages alike, so what stops a watcher's
/// gradient or its read of the weights here is the router's own access
/// control.
#[test]
fn through_a_router_each_peer_still_does_only_what_its_role_may() {
    roles(true, true);
}

/// The positive control of the test above: the same deployment with its
/// access control off lets the worker's credential show a fake progress and
/// a fake server token, and stop the legit worker in the server's name.
#[test]
fn without_the_access_control_the_same_forgeries_get_through() {
    roles(false, false);
}

fn roles(acl: bool, via_router: bool) {
    let mut c = Cluster::new(ENDLESS);
    let d = c.tmp().to_path_buf();
    let repo = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let make = |dir: &std::path::Path| {
        let out = Command::new("bash")
            .arg(repo.join("deploy/zenoh/make-certs"))
            .arg(dir)
            .output()
            .expect("bash runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    make(&d.join("certs"));
    make(&d.join("other"));
    let certs = d.join("certs").display().to_string();
    let other = d.join("other").display().to_string();
    let server_text = fs::read_to_string(repo.join("deploy/zenoh/server.json5"))
        .unwrap()
        .replace("deploy/zenoh/certs", &certs);
    assert!(server_text.contains("enabled: true"), "the ACL is on");
    let server_text = if acl {
        server_text
    } else {
        server_text.replace("enabled: true", "enabled: false")
    };
    let server_cfg = d.join("server.json5");
    fs::write(&server_cfg, &server_text).unwrap();
    let server_cfg = server_cfg.display().to_string();
    let worker_cfg = format!("{certs}/worker.json5");
    let watcher_cfg = format!("{certs}/watcher.json5");
    let worker_text = fs::read_to_string(&worker_cfg).unwrap();
    let variant = |name: &str, edit: &dyn Fn(&str) -> String| {
        let p = d.join(name);
        fs::write(&p, edit(&worker_text)).unwrap();
        p.display().to_string()
    };
    let no_cert = variant("no-cert.json5", &|t| {
        t.lines()
            .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
            .collect::<Vec<_>>()
            .join("\n")
    });
    let foreign_ca = variant("foreign-ca.json5", &|t| t.replace(&certs, &other));
    let wrong_pwd = variant("wrong-password.json5", &|t| {
        let (a, b) = t.split_once("password: \"").unwrap();
        let rest = &b[b.find('"').unwrap()..];
        format!("{a}password: \"guess{rest}")
    });
    let no_pwd = variant("no-password.json5", &|t| {
        t.lines()
            .filter(|l| !l.contains("usrpwd"))
            .collect::<Vec<_>>()
            .join("\n")
    });
    let port = c.port;
    let server_ep = format!("quic/127.0.0.1:{port}");
    let router_port = cluster::free_port().unwrap();
    // where every client connects: the server, or this host's router
    let tls = if via_router {
        format!("quic/127.0.0.1:{router_port}")
    } else {
        server_ep.clone()
    };
    let plain_port = if via_router { router_port } else { port };
    let cfg = fs::read_to_string(c.config()).unwrap().replace(
        &format!("[net]\nlisten = \"tcp/127.0.0.1:{port}\"\nconnect = \"tcp/127.0.0.1:{port}\"\n"),
        &format!(
            "[net]\nlisten = \"quic/127.0.0.1:{port}\"\nconnect = \"{tls}\"\nzenoh_config = \"{server_cfg}\"\nrequire_auth = true\n"
        ),
    );
    assert!(cfg.contains("require_auth"), "{cfg}");
    fs::write(c.config(), &cfg).unwrap();
    // require_auth refuses a plain TCP listener, and says what to do
    let out = Command::new(biped())
        .args([
            "param-server",
            "--config",
            &c.config(),
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("require_auth") && err.contains("quic/"),
        "{err}"
    );

    c.server();
    if via_router {
        let router_cfg = d.join("router.json5");
        let text = fs::read_to_string(repo.join("deploy/zenoh/router.json5"))
            .unwrap()
            .replace("deploy/zenoh/certs", &certs);
        assert!(text.contains("enabled: true"), "the router's ACL is on");
        fs::write(&router_cfg, text).unwrap();
        let (rc, login) = (
            router_cfg.display().to_string(),
            format!("{certs}/router.user"),
        );
        c.spawn(
            "router",
            &[
                "router",
                "--listen",
                &tls,
                "--connect",
                &server_ep,
                "--zenoh-config",
                &rc,
                "--login-file",
                &login,
            ],
        );
    }
    let cfgp = c.config();
    let legit = c.spawn(
        "legit",
        &[
            "worker",
            "--config",
            &cfgp,
            "--id",
            "legit",
            "--zenoh-config",
            &worker_cfg,
            "--connect",
            &tls,
        ],
    );
    let run = c.run.clone();
    let rt = process::runtime().unwrap();
    let logs = c.logs();
    rt.block_on(async {
        let watcher = client(&tls, Some(watcher_cfg.clone())).await;
        let worker = client(&tls, Some(worker_cfg.clone())).await;
        let before = progress_until(
            &watcher,
            &run,
            90,
            &format!("the worker with credentials trains\n{logs}"),
            |p| p.gradients.get("legit").copied().unwrap_or(0) >= 5,
        )
        .await;
        // the worker's credential reads the weights; the watcher's cannot
        let read = |s: &zenoh::Session| {
            let (s, run) = (s.clone(), run.clone());
            async move {
                let replies = s
                    .get(proto::keys::weights(&run))
                    .timeout(Duration::from_secs(2))
                    .await
                    .unwrap();
                replies
                    .recv_async()
                    .await
                    .ok()
                    .and_then(|r| r.result().ok().map(|s| s.payload().to_bytes().into_owned()))
            }
        };
        let bytes = read(&worker).await.expect("the worker reads the weights");
        let (_, w) = proto::decode_weights(&bytes, &run, None).expect("weights decode");
        assert!(w.version > 0);
        if acl {
            assert!(read(&watcher).await.is_none(), "a watcher read the weights");
        }
        let (n, incarnation) = (w.weights.len(), w.incarnation);
        let stranger_grad = |sender: &str| {
            let g = proto::Gradient {
                base_version: w.version,
                incarnation,
                seq: 1,
                steps: 10,
                period: 10,
                episode_reward: 0.0,
                losses: Default::default(),
                grad: vec![1.0; n],
                wants_weights: false,
            };
            let env = proto::Envelope {
                run: run.clone(),
                sender: sender.into(),
            };
            proto::encode_gradient(&env, &g)
        };
        // strangers, all at once; the first is the control: the same code
        // path with the worker's credential must read the weights
        let strangers: Vec<(&str, Option<String>, String)> = vec![
            ("control", Some(worker_cfg.clone()), tls.clone()),
            ("plain-tcp", None, format!("tcp/127.0.0.1:{plain_port}")),
            ("no-client-cert", Some(no_cert.clone()), tls.clone()),
            ("foreign-ca", Some(foreign_ca.clone()), tls.clone()),
            ("wrong-password", Some(wrong_pwd.clone()), tls.clone()),
            ("no-password", Some(no_pwd.clone()), tls.clone()),
        ];
        let mut tasks = Vec::new();
        for (name, zc, ep) in strangers {
            let run = run.clone();
            let grad = stranger_grad(name);
            tasks.push(tokio::spawn(async move {
                let netc = net::NetConfig {
                    connect: ep.clone(),
                    zenoh_config: zc,
                    ..net::NetConfig::default()
                };
                let cfg = net::config(&netc, net::Role::Connect, &ep).unwrap();
                match tokio::time::timeout(Duration::from_secs(8), zenoh::open(cfg)).await {
                    Ok(Ok(s)) => {
                        // opened: it must still see nothing and change nothing
                        let replies = s
                            .get(proto::keys::weights(&run))
                            .timeout(Duration::from_secs(2))
                            .await
                            .unwrap();
                        let got = replies
                            .recv_async()
                            .await
                            .ok()
                            .and_then(|r| r.result().ok().cloned());
                        if name == "control" {
                            assert!(got.is_some(), "the control could not read the weights");
                            let _ = s.close().await;
                            return "control: session opened, read the weights".to_string();
                        }
                        assert!(got.is_none(), "{name} read the weights");
                        let _ = s.put(proto::keys::grad(&run, name), grad).await;
                        let _ = s.close().await;
                        format!("{name}: session opened, saw nothing")
                    }
                    Ok(Err(e)) => format!("{name}: refused ({e})"),
                    Err(_) => format!("{name}: not connected within 8 s"),
                }
            }));
        }
        for t in tasks {
            let said = t.await.expect("stranger task");
            eprintln!("{said}");
            if said.starts_with("control") {
                assert!(said.contains("read the weights"), "{said}");
            }
        }
        // what the worker's credential may not do: the server's messages,
        // in the server's own name, with its real incarnation
        let me = proto::Envelope {
            run: run.clone(),
            sender: proto::keys::server_sender(incarnation),
        };
        let pin = pinning_weights(&me, incarnation, n);
        const FAKE: u64 = 424_242;
        let fake_progress = proto::Progress {
            version: FAKE,
            done: true,
            ..proto::Progress::default()
        };
        let forged = [
            (proto::keys::weights(&run), pin),
            (
                proto::keys::control(&run),
                proto::encode_json(&me, &proto::Control::Stop),
            ),
            (
                proto::keys::progress(&run),
                proto::encode_json(&me, &fake_progress),
            ),
        ];
        let progress = watcher
            .declare_subscriber(proto::keys::progress(&run))
            .await
            .unwrap();
        put_all(&worker, &forged).await;
        let fake_server = worker
            .liveliness()
            .declare_token(proto::keys::alive(&run, "server", "00000000000000ab"))
            .await;
        // and the watcher's: a gradient
        let _ = watcher
            .put(proto::keys::grad(&run, "watcher"), stranger_grad("watcher"))
            .await;
        if !acl {
            // the fake progress reaches the watcher, the fake token is seen
            progress_on(&progress, &run, 30, "the fake progress", |p| {
                p.version == FAKE
            })
            .await;
            let tokens = watcher
                .liveliness()
                .get(proto::keys::alive_all(&run, "server"))
                .await
                .unwrap();
            let mut n = 0;
            while tokens.recv_async().await.is_ok() {
                n += 1;
            }
            assert_eq!(n, 2, "the fake server token is not seen");
            drop(fake_server);
            worker.close().await.unwrap();
            watcher.close().await.unwrap();
            return;
        }
        drop(progress);
        // the legit worker goes on, refused nothing (nothing reached it), and
        // no stranger's gradient was applied; the fake progress never shows
        progress_until(&watcher, &run, 60, "training goes on", |p| {
            assert_ne!(p.version, FAKE, "the worker's credential posted progress");
            assert!(
                p.gradients.keys().all(|k| k == "legit"),
                "a stranger's gradient was applied: {:?}",
                p.gradients
            );
            assert_eq!(
                p.worker_dropped.get("legit").copied().unwrap_or(0),
                0,
                "a forgery reached the worker"
            );
            p.gradients["legit"] > before.gradients["legit"] + 5
        })
        .await;
        let tokens = watcher
            .liveliness()
            .get(proto::keys::alive_all(&run, "server"))
            .await
            .unwrap();
        let mut servers = Vec::new();
        while let Ok(t) = tokens.recv_async().await {
            if let Ok(s) = t.result() {
                servers.push(s.key_expr().to_string());
            }
        }
        assert_eq!(
            servers,
            [proto::keys::alive(
                &run,
                "server",
                &proto::keys::incarnation_id(incarnation)
            )],
            "the worker's credential declared a server token"
        );
        drop(fake_server);
        worker.close().await.unwrap();
        watcher.close().await.unwrap();
    });
    if acl {
        assert!(c.procs[legit].running(), "the legit worker was stopped");
    } else {
        let stopped = c.procs[legit].wait_or_kill(Duration::from_secs(20));
        assert!(
            stopped,
            "the stop in the server's name did not stop the worker"
        );
    }
}

/// The pinning attack: well-formed weights of the live server's
/// incarnation at version `u64::MAX` (all zero).
fn pinning_weights(me: &proto::Envelope, incarnation: u64, n: usize) -> Vec<u8> {
    proto::encode_weights(
        me,
        &proto::Weights {
            version: u64::MAX,
            incarnation,
            episodes: 0,
            acks: Default::default(),
            weights: vec![0.0; n],
        },
    )
}

#[test]
fn a_full_disk_holds_back_the_run_files_but_not_training_and_loses_no_episode() {
    let (mut c, server) = Cluster::serving(ENDLESS, 1);
    c.wait_episodes(20, 120);
    let pid = c.procs[server].pid().to_string();
    let metrics = c.dir().metrics_path();
    // a file-size limit just above metrics.jsonl's size: its next lines,
    // every checkpoint and model write fail (EFBIG), as on a full disk
    let limit = fs::metadata(&metrics).unwrap().len() + 2000;
    let prlimit = |soft: &str| {
        let out = Command::new("prlimit")
            .args(["--pid", &pid, &format!("--fsize={soft}:unlimited")])
            .output()
            .expect("prlimit (util-linux) runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    prlimit(&limit.to_string());
    // training goes on: the server counts episodes the file cannot hold
    // (the server's own log is under the same limit: the test reads the
    // files and the progress, not the log)
    let rt = process::runtime().unwrap();
    let endpoint = c.endpoint();
    let run = c.run.clone();
    let (ck_full, on_disk) = rt.block_on(async {
        let session = client(&endpoint, None).await;
        let sub = progress_subscriber(&session, &run).await;
        progress_on(&sub, &run, 120, "40 episodes counted past the file", |p| {
            p.episodes >= c.episodes() + 40
        })
        .await;
        // the server has been refusing writes for 40 episodes: a checkpoint
        // written before the limit (and renamed just after it) is in place
        // by now, and none may follow while the limit holds
        let ck_full = c.newest_checkpoint();
        let p = progress_on(&sub, &run, 120, "40 more episodes past the file", |p| {
            p.episodes >= c.episodes() + 80
        })
        .await;
        session.close().await.unwrap();
        (ck_full, p.episodes)
    });
    assert!(c.procs[server].running(), "{}", c.logs());
    assert!(fs::metadata(&metrics).unwrap().len() <= limit);
    assert_eq!(
        c.newest_checkpoint(),
        ck_full,
        "no checkpoint while the disk is full"
    );
    // space returns: the kept lines are written, checkpoints resume
    prlimit("unlimited");
    c.wait_episodes(on_disk, 60);
    c.wait_for("a new checkpoint", 60, || {
        (c.newest_checkpoint() != ck_full).then_some(())
    });
    c.procs[server].terminate();
    let s = c.wait_summary(60);
    let numbers = c.episode_numbers();
    assert_eq!(
        numbers,
        (1..=s.episodes).collect::<Vec<_>>(),
        "every episode on disk once, in order: {s:?}"
    );
    // no half line, no temporary file left behind
    let left: Vec<_> = fs::read_dir(c.dir().checkpoints())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
