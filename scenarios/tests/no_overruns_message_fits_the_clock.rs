//! Stop 22's review, finding 6: a real-time run's `no_overruns` said "(a lockstep run never
//! overruns: virtual time has no deadline to miss)". The note now fits the run's clock
//! (docs/bad-input.md, "Fixed later (stop 22)"). The real-time run is 0.3 s of wall time.

use std::path::Path;

use scenarios::can_runner::TestSwitches;
use scenarios::realtime_runner::{run_realtime, RealtimeOptions};
use scenarios::runner::run;
use scenarios::scenario::{parse, Scenario};

fn scenario(clock: &str) -> Scenario {
    let text = format!(
        "name = \"rt_tiny\"\n{clock}\n[end]\ntime_s = 0.3\n[[drive.segment]]\nkind = \"idle\"\n\
         duration_s = 0.3\n[[check]]\nname = \"overruns\"\nkind = \"no_overruns\"\n\
         max = 1000000\n"
    );
    parse("rt_tiny.toml", &text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_real_time_runs_no_overruns_says_what_an_overrun_is_not_that_lockstep_has_none() {
    let s = scenario("clock = \"realtime\"");
    let out = run_realtime(
        &s,
        TestSwitches::default(),
        RealtimeOptions::default(),
        &mut scenarios::tap::NoTap,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let c = &out.result.checks[0];
    let n = out.result.summary.overruns;
    assert_eq!(
        c.message,
        format!(
            "overruns: {n} overruns, allowed 1000000 (ticks whose wall-clock deadline passed \
             before they could start)"
        )
    );
}

#[test]
fn a_lockstep_runs_no_overruns_still_says_why_it_has_none() {
    let out = run(&scenario(""), &|_| {}).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        out.result.checks[0].message,
        "overruns: 0 overruns, allowed 1000000 (a lockstep run never overruns: virtual time has \
         no deadline to miss)"
    );
}
