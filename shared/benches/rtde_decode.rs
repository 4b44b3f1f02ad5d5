//! RTDE data-package decode time for the controller's 500 Hz output recipe.
//!
//! `cargo bench -p shared --bench rtde_decode` prints a table: framing + message decode + value
//! decode of one package, median and p99 over batches of packages (the target is under
//! 1 us per package).

use shared::rtde::{Direction, Message, PackageType, Recipe, Value, decode, next_frame};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let variables = "timestamp,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,ft_raw_wrench,\
                     robot_mode,safety_mode,safety_status_bits,runtime_state,actual_q,\
                     output_int_register_0,output_double_register_0";
    let (types, recipe) = Recipe::answer_setup(1, variables);
    let served = recipe.expect("every variable is known");
    // The client's view of the same recipe, built from the setup reply as the UR3e client does.
    let recipe = Recipe::from_setup_reply(PackageType::SetupOutputs, 1, variables, &types)
        .expect("reply parses");
    assert_eq!(served, recipe);
    let mut values = recipe.zero_values();
    for (i, v) in values.iter_mut().enumerate() {
        *v = match *v {
            Value::Double(_) => Value::Double(i as f64 * 0.5),
            Value::Vector6d(_) => Value::Vector6d([0.1 * i as f64; 6]),
            Value::Int32(_) => Value::Int32(i as i32),
            Value::Uint32(_) => Value::Uint32(i as u32),
            other => other,
        };
    }
    let mut package = Vec::new();
    recipe.encode(&values, &mut package).expect("encodes");

    let mut out = recipe.zero_values();
    let batch = 1000;
    let mut per_package_ns = Vec::new();
    for _ in 0..300 {
        let t = Instant::now();
        for _ in 0..batch {
            let bytes = black_box(&package[..]);
            let frame = next_frame(bytes).expect("frames").expect("complete");
            let Ok(Message::DataPackage { recipe_id, payload }) =
                decode(&frame, Direction::FromController)
            else {
                panic!("not a data package");
            };
            recipe
                .decode_into(recipe_id, payload, &mut out)
                .expect("decodes");
            black_box(&out);
        }
        per_package_ns.push(t.elapsed().as_nanos() as f64 / batch as f64);
    }
    per_package_ns.sort_by(f64::total_cmp);
    let pct = |p: f64| per_package_ns[((per_package_ns.len() - 1) as f64 * p) as usize];
    println!("| benchmark | package bytes | fields | median ns | p99 ns | max ns |");
    println!("| --- | --- | --- | --- | --- | --- |");
    println!(
        "| RTDE data package decode (frame + message + values) | {} | {} | {:.0} | {:.0} | {:.0} |",
        package.len(),
        recipe.len(),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
}
