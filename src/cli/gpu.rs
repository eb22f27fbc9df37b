use deepavo::gpu::{Engine, GpuConv, SHADERS};

#[derive(clap::Args)]
pub struct GpuArgs {}

pub fn run(_args: GpuArgs) -> deepavo::Result<()> {
    let engine = Engine::new()?;
    let ctx = &engine.ctx;
    outln!("adapter: {}", ctx.describe())?;
    outln!("max storage binding: {} bytes", ctx.info.max_storage_buffer_binding_size)?;
    outln!("max buffer: {} bytes", ctx.info.max_buffer_size)?;
    outln!(
        "timestamp queries: {}, inside passes: {}, shader f16: {}, subgroups: {}",
        ctx.features.timestamp_query,
        ctx.features.timestamp_query_inside_passes,
        ctx.features.shader_f16,
        if ctx.features.subgroup {
            format!("true (at least {} lanes)", ctx.features.subgroup_min_size)
        } else {
            "false".into()
        }
    )?;
    outln!(
        "convolutions: {}, fully connected: {}",
        GpuConv::shader_for(&ctx.features).spec().name,
        deepavo::gpu::head::shader_for(&ctx.features).spec().name
    )?;
    let compiled = SHADERS.iter().filter(|s| !s.subgroup || ctx.features.subgroup).count();
    outln!("{compiled} shaders compiled")?;
    Ok(())
}
