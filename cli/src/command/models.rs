//! `hcswarm models`: the policy server's admin client, and fixture bundles.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
use hcswarm_core::Task;
use hcswarm_inference::import::{ImportSpec, import_bundle};
use hcswarm_policy_server::client::upload_request;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ModelsArgs {
    /// Policy server admin URL.
    #[arg(long, global = true, default_value = "http://127.0.0.1:8686")]
    pub server: String,
    /// Bearer token for mutating calls.
    #[arg(
        long,
        global = true,
        env = "HCSWARM_TOKEN",
        hide_env_values = true,
        default_value = ""
    )]
    pub token: String,
    #[command(subcommand)]
    pub command: ModelsCommand,
}

#[derive(Subcommand, Debug)]
pub enum ModelsCommand {
    /// List the repository's bundles.
    List,
    /// Upload a bundle directory (validated by the server before it is stored).
    Push {
        dir: PathBuf,
        /// Activate it once stored.
        #[arg(long)]
        activate: bool,
    },
    /// Make a stored bundle the active one.
    Activate {
        name: String,
        #[arg(value_name = "VERSION")]
        bundle_version: String,
    },
    /// Return to the previously active bundle.
    Rollback,
    /// Delete an inactive bundle.
    Delete {
        name: String,
        #[arg(value_name = "VERSION")]
        bundle_version: String,
    },
    /// Turn ONNX graphs exported elsewhere (`torch.onnx.export`) into a validated bundle:
    /// input and output names and shapes, opset and operators checked, the bundle loaded and
    /// tried as the policy server loads it, manifest and checksums written (the Python
    /// package's `hcswarm.import_bundle` adds a parity run against onnxruntime; docs/python.md).
    Import {
        /// The actor: input `obs` [batch, obs_dim] (and `consensus` [batch, C]), output
        /// `action` [batch, 2] in [-1, 1].
        actor: PathBuf,
        /// HC-MARL's consensus model: input `obs_history` [batch, H, obs_dim], outputs
        /// `consensus` [batch, C] and `classes` [batch, layers] (int64).
        #[arg(long)]
        consensus: Option<PathBuf>,
        /// The task the policy was trained on.
        #[arg(long)]
        task: Task,
        /// Bundle name.
        #[arg(long)]
        name: String,
        #[arg(long, default_value = "1")]
        bundle_version: String,
        /// Directory to write the bundle into.
        #[arg(long)]
        out: PathBuf,
        /// The team size it was trained for: recorded, and sizes the encoder's arena (the
        /// default arena grows beyond 10 robots) [default: 3].
        #[arg(long)]
        agents: Option<usize>,
        /// Classes per consensus layer, recorded in the manifest (the model holds them).
        #[arg(long, default_value_t = 4)]
        classes: usize,
        /// Steps between a consensus layer's observations, recorded in the manifest [default:
        /// what the graph's history implies, (H - 1) / (layers - 1)].
        #[arg(long)]
        stride: Option<usize>,
    },
    /// Write an untrained bundle with seeded weights (for trying the server; its actions mean nothing).
    Fixture {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "rendezvous")]
        task: Task,
        #[arg(long, default_value = "fixture")]
        name: String,
        #[arg(long, default_value = "1")]
        bundle_version: String,
        /// Without a consensus model (MAPPO-shaped).
        #[arg(long)]
        no_consensus: bool,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

pub fn run(args: ModelsArgs) -> Result<()> {
    let client = reqwest::blocking::Client::new();
    let base = args.server.trim_end_matches('/');
    let answer = |resp: reqwest::Result<reqwest::blocking::Response>| -> Result<serde_json::Value> {
        let resp = resp.with_context(|| format!("reaching the policy server at {base}"))?;
        let status = resp.status();
        let body: serde_json::Value = resp.json().unwrap_or(serde_json::Value::Null);
        if !status.is_success() {
            let message = body["error"].as_str().unwrap_or("no error message");
            bail!("server refused ({status}): {message}");
        }
        Ok(body)
    };
    let body = match args.command {
        ModelsCommand::List => answer(client.get(format!("{base}/v2/repository/index")).send())?,
        ModelsCommand::Push { dir, activate } => {
            answer(upload_request(&client, base, &args.token, &dir, activate)?.send())?
        }
        ModelsCommand::Activate {
            name,
            bundle_version: version,
        } => answer(
            client
                .post(format!(
                    "{base}/v2/repository/models/{name}/versions/{version}/activate"
                ))
                .bearer_auth(&args.token)
                .send(),
        )?,
        ModelsCommand::Rollback => answer(
            client
                .post(format!("{base}/v2/repository/rollback"))
                .bearer_auth(&args.token)
                .send(),
        )?,
        ModelsCommand::Delete {
            name,
            bundle_version: version,
        } => answer(
            client
                .delete(format!(
                    "{base}/v2/repository/models/{name}/versions/{version}"
                ))
                .bearer_auth(&args.token)
                .send(),
        )?,
        ModelsCommand::Import {
            actor,
            consensus,
            task,
            name,
            bundle_version: version,
            out,
            agents,
            classes,
            stride,
        } => {
            let spec = ImportSpec {
                task,
                name,
                version,
                actor,
                consensus,
                classes,
                stride,
                agents,
                encoder: hcswarm_sim::TaskConfig::new(task, agents.unwrap_or(3)).encoder(),
                sample_observation: None,
            };
            let imported = import_bundle(&spec, &out).context("importing the bundle")?;
            let m = &imported.manifest;
            serde_json::json!({
                "written": imported.dir, "name": m.name, "version": m.version,
                "algorithm": m.algorithm, "task": m.task, "history": m.history,
                "onnx_opset": m.onnx_opset, "files": m.files,
            })
        }
        ModelsCommand::Fixture {
            out,
            task,
            name,
            bundle_version: version,
            no_consensus,
            seed,
        } => {
            let spec = if no_consensus {
                FixtureSpec::mappo(&name, &version, task, seed)
            } else {
                FixtureSpec::hcmarl(&name, &version, task, seed)
            };
            let manifest = write_fixture_bundle(&out, &spec)?;
            serde_json::json!({ "written": out, "name": manifest.name, "version": manifest.version, "untrained": true })
        }
    };
    if !body.is_null() {
        println!("{}", serde_json::to_string_pretty(&body)?);
    }
    Ok(())
}
