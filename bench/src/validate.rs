//! `bench validate`: the paper's design checks, as a table or one JSON object.

use std::process::ExitCode;

use scenarios::design_checks::{validate, DesignCase, LoopKind};

#[derive(clap::Args)]
pub struct Args {
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// The loop the checks run on: `can` (every signal through frames on the virtual bus) or
    /// `direct` (function calls). The hybrid NEDC runs on both for the loop agreement.
    #[arg(long = "loop", value_enum, default_value_t = LoopArg::Can)]
    loop_kind: LoopArg,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum LoopArg {
    Direct,
    Can,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let case = DesignCase {
        loop_kind: match args.loop_kind {
            LoopArg::Direct => LoopKind::Direct,
            LoopArg::Can => LoopKind::Can,
        },
        ..DesignCase::default()
    };
    let report = validate(&case);
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        outln!(
            "{:<24} {:>10} {:>10}  {:<6} target",
            "check",
            "paper",
            "ours",
            "result"
        );
        for c in &report.checks {
            outln!(
                "{:<24} {:>10.2} {:>10.2}  {:<6} {}",
                c.name,
                c.paper,
                c.ours,
                if c.pass { "pass" } else { "FAIL" },
                c.target
            );
        }
        outln!();
        outln!(
            "battery voltage on NEDC: {:.0} .. {:.0} V (paper {:.0} .. {:.0} V)",
            report.battery_voltage_min_v,
            report.battery_voltage_max_v,
            scenarios::design_checks::paper::BATTERY_VOLTAGE_V.0,
            scenarios::design_checks::paper::BATTERY_VOLTAGE_V.1
        );
        outln!(
            "battery current on NEDC: {:.0} .. {:.0} A (paper {:.0} .. {:.0} A)",
            report.battery_current_min_a,
            report.battery_current_max_a,
            scenarios::design_checks::paper::BATTERY_CURRENT_A.0,
            scenarios::design_checks::paper::BATTERY_CURRENT_A.1
        );
        outln!(
            "NEDC: {:.3} km, SOC {:.3} -> {:.3}, tractive energy {:.2} MJ, raw fuel {:.2} l/100 km",
            report.nedc_distance_km,
            report.nedc_soc_start,
            report.nedc_soc_end,
            report.wheel_energy_positive_mj,
            report.nedc_hybrid.fuel_raw_l_per_100km
        );
        let balance = &report.nedc_charge_balance;
        let runs: Vec<String> = balance
            .runs
            .iter()
            .map(|r| {
                format!(
                    "SOC {:.2} -> {:.3}: {:+.2} MJ, {:.2}",
                    r.soc_start, r.soc_end, r.battery_net_energy_mj, r.fuel_raw_l_per_100km
                )
            })
            .collect();
        outln!(
            "charge balance ({}): {:.2} l/100 km at zero net battery energy, {:+.3} l/100 km per MJ \
             drawn (fuel-to-battery efficiency {:.2}), fit within {:.3} l/100 km{}",
            runs.join("; "),
            balance.fuel_l_per_100km,
            balance.fuel_per_battery_energy_l_100km_mj,
            balance.fuel_to_battery_efficiency,
            balance.fit_residual_max_l_100km,
            if balance.extrapolated {
                " (extrapolated)"
            } else {
                ""
            }
        );
        outln!(
            "hybrid NEDC: direct loop {:.2} l/100 km, CAN loop {:.2} l/100 km ({:+.2} %); bus load max {:.1} %",
            report.nedc_hybrid_direct_l_per_100km,
            report.nedc_hybrid_can_l_per_100km,
            report.loop_fuel_difference_pct,
            report.bus_load_pct_max
        );
        outln!(
            "all pass: {} (loop: {:?})",
            report.all_pass,
            report.loop_kind
        );
    }
    Ok(if report.all_pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
