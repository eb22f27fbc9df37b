use deepavo::gpu::{Engine, SHADERS};

#[derive(clap::Args)]
pub struct GpuArgs {}

pub fn run(_args: GpuArgs) -> deepavo::Result<()> {
    let engine = Engine::new()?;
    let ctx = &engine.ctx;
    println!("adapter: {}", ctx.describe());
    println!("max storage binding: {} bytes", ctx.info.max_storage_buffer_binding_size);
    println!("max buffer: {} bytes", ctx.info.max_buffer_size);
    println!(
        "timestamp queries: {}, inside passes: {}, shader f16: {}",
        ctx.features.timestamp_query, ctx.features.timestamp_query_inside_passes, ctx.features.shader_f16
    );
    println!("{} shaders compiled", SHADERS.len());
    Ok(())
}
