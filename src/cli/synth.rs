//! `focusreg synth`: simulated bin-picking scenes of one object in the bench layout.

use std::path::PathBuf;

use focusreg::synth::{PlacementParams, SensorParams, SynthConfig, load_model, write_set};

#[derive(clap::Args, Debug)]
#[command(after_help = "Writes OUT/manifest.json, OUT/models/{models.json,<object>.stl} and \
    OUT/scenes/<object>_<kkk>/{scene.ply,gt.json} (+ labels.bin with --labels: one little-endian \
    int16 per scene.ply point, the instance id or -1 for bin and distractors). Running it again \
    with another object into the same OUT adds that object to the set.\n\nBuilt-in parts: bracket, \
    nut, screw, box, cylinder, hex_prism, tee, gear; near misses: gear_z12, gear_z20, gear_small, \
    nut_m12, nut_m20, screw_m10x30, screw_m8x40, washer.")]
pub struct Args {
    /// Model: a mesh file in metres (STL, OBJ, PLY with faces) or builtin:NAME (see `focusreg synth
    /// --help` below for the names).
    #[arg(long, default_value = "builtin:bracket")]
    pub mesh: String,
    /// Output set folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Scenes to make.
    #[arg(long, default_value_t = 5)]
    pub scenes: usize,
    /// Exactly this many copies per scene (instead of --n-min/--n-max).
    #[arg(long, conflicts_with_all = ["n_min", "n_max"])]
    pub instances: Option<usize>,
    /// Fewest copies per scene [default: 8].
    #[arg(long)]
    pub n_min: Option<usize>,
    /// Most copies per scene (also sizes the bin) [default: 20].
    #[arg(long)]
    pub n_max: Option<usize>,
    /// Seed of the first scene; scene k uses seed + k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width and height in pixels.
    #[arg(long, num_args = 2, value_names = ["W", "H"], default_values_t = [640u32, 480])]
    pub res: Vec<u32>,
    /// Vertical field of view in degrees.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f64,
    /// Share of the image the outer bin rim spans (sets the camera height).
    #[arg(long, default_value_t = 0.64)]
    pub fill: f64,
    /// Gaussian depth noise sigma in metres.
    #[arg(long, default_value_t = 0.0003)]
    pub noise: f64,
    /// Distractor boxes/cylinders per scene (in the cloud, not in gt.json).
    #[arg(long, default_value_t = 0)]
    pub clutter: usize,
    /// Another part mixed into the bin (a mesh file or builtin:NAME; repeatable): dropped with
    /// the copies, in the cloud and labels (-1), not in gt.json. Near-miss parts (another size
    /// of the same family) test that the service does not pose them as the model.
    #[arg(long = "distractor", value_name = "MESH")]
    pub distractors: Vec<String>,
    /// Fewest distractor parts per scene (each a uniformly drawn --distractor) [default: 0].
    #[arg(long)]
    pub n_distractors_min: Option<usize>,
    /// Most distractor parts per scene [default: 6 with --distractor, else 0].
    #[arg(long)]
    pub n_distractors_max: Option<usize>,
    /// Bins with no copy of the model (only distractors and clutter): a correct result is
    /// no pose at all. Same as --instances 0.
    #[arg(long, conflicts_with_all = ["instances", "n_min", "n_max"])]
    pub empty: bool,
    /// Depth quantisation step in metres (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub quantization: f64,
    /// Share of depth-edge pixels that return a mixed (flying) depth, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub flying_pixels: f64,
    /// Incidence angle in degrees beyond which returns drop out (all lost 10 degrees further;
    /// 0: none).
    #[arg(long, default_value_t = 0.0)]
    pub grazing_deg: f64,
    /// Random orientations tried per copy, keeping the lowest-resting one: 1 keeps orientations
    /// uniform; more gives flatter, more physical-looking piles (orientations then biased).
    #[arg(long, default_value_t = 1)]
    pub orientation_tries: usize,
    /// Object name [default: the builtin name or the file stem].
    #[arg(long)]
    pub name: Option<String>,
    /// Also write labels.bin per scene (training data only).
    #[arg(long)]
    pub labels: bool,
    /// The set name recorded in manifest.json.
    #[arg(long, default_value = "synth")]
    pub set_name: String,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (mesh, default_name) = load_model(&args.mesh)?;
    let instances = if args.empty { Some(0) } else { args.instances };
    let n_range = match instances {
        Some(n) => (n, n),
        None => {
            let lo = args.n_min.unwrap_or(8);
            (lo, args.n_max.unwrap_or(20.max(lo)))
        }
    };
    let distractors = args
        .distractors
        .iter()
        .map(|spec| load_model(spec).map(|(mesh, name)| (name, mesh)))
        .collect::<Result<Vec<_>, _>>()?;
    let d_hi = args.n_distractors_max.unwrap_or(if distractors.is_empty() { 0 } else { 6 });
    let n_distractors = (args.n_distractors_min.unwrap_or(0).min(d_hi), d_hi);
    let cfg = SynthConfig {
        object: args.name.unwrap_or(default_name),
        source: args.mesh.clone(),
        set_name: args.set_name,
        scenes: args.scenes,
        n_range,
        seed: args.seed,
        res: (args.res[0], args.res[1]),
        fov_vertical_deg: args.fov,
        fill: args.fill,
        noise_sigma: args.noise,
        clutter: args.clutter,
        labels: args.labels,
        distractors,
        n_distractors,
        sensor: SensorParams {
            quantization: args.quantization,
            flying_pixels: args.flying_pixels,
            grazing_deg: args.grazing_deg,
        },
        placement: PlacementParams {
            orientation_tries: args.orientation_tries,
            ..PlacementParams::default()
        },
        ..SynthConfig::default()
    };
    let s = write_set(&args.out, &mesh, &cfg)?;
    let total: f64 = s.scene_seconds.iter().sum();
    println!(
        "{}: {} scenes in {} (bin {:.3} x {:.3} x {:.3} m, camera {:.3} m), {} symmetries ({:.2}s), \
         {:.2}s per scene",
        cfg.object,
        s.scenes.len(),
        args.out.display(),
        s.bin_inner[0],
        s.bin_inner[1],
        s.bin_inner[2],
        s.cam_height,
        s.model.num_symmetries.unwrap_or(0),
        s.symmetry_seconds,
        total / s.scenes.len().max(1) as f64
    );
    Ok(())
}
