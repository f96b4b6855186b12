// The shipped Foxglove layout (assets/foxglove/quadrig-layout.json) against messages as
// Foxglove decodes them: which message paths its panels plot, which topics its 3D panel
// shows, and whether a decoded message gives each path a number.

import { readFileSync } from "node:fs";

// The schemas Foxglove's 3D panel takes each kind of topic in, by name.
export const SCENE_SCHEMAS = {
  tf: "foxglove.FrameTransform",
  pose: "foxglove.PoseInFrame",
  scene: "foxglove.SceneUpdate",
};

/** The layout's plotted message paths, the 3D panel's topics and its followed frame. */
export function readLayout(path) {
  const layout = JSON.parse(readFileSync(path, "utf8"));
  const plots = [];
  const scene = { topics: [], follow: undefined };
  for (const [id, cfg] of Object.entries(layout.configById ?? {})) {
    if (id.startsWith("Plot!")) {
      for (const p of cfg.paths ?? []) {
        plots.push({ panel: id, path: p.value });
      }
    } else if (id.startsWith("3D!")) {
      scene.topics.push(...Object.keys(cfg.topics ?? {}));
      scene.follow = cfg.followTf;
    }
  }
  if (plots.length === 0 || scene.topics.length === 0) {
    throw new Error(`${path}: no plot paths or no 3D topics`);
  }
  return { plots, scene };
}

/** Splits `/plant/state.pos[0]` into its topic (one of `topics`) and its field steps. */
export function splitPath(path, topics) {
  const topic = [...topics]
    .filter((t) => path.startsWith(`${t}.`))
    .sort((a, b) => b.length - a.length)[0];
  if (topic === undefined) {
    return undefined;
  }
  const steps = [];
  for (const part of path.slice(topic.length + 1).split(".")) {
    const m = /^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$/.exec(part);
    if (!m) {
      throw new Error(`${path}: a message path step Foxglove would not read: ${part}`);
    }
    steps.push(m[1]);
    for (const i of m[2].matchAll(/\[(\d+)\]/g)) {
      steps.push(Number(i[1]));
    }
  }
  return { topic, steps };
}

/** The value at `steps` in a decoded message, as a number (bigints too), or undefined. */
export function valueAt(msg, steps) {
  let v = msg;
  for (const s of steps) {
    if (v === null || v === undefined) {
      return undefined;
    }
    v = v[s];
  }
  if (typeof v === "bigint") {
    return Number(v);
  }
  return typeof v === "number" ? v : undefined;
}

/**
 * Checks the layout against decoded messages: `seen` maps a topic to its schema name
 * and the messages decoded on it (or a sample of them). Returns the problems, and a line
 * per plot path. A plotted topic in `optional` may be absent (the timing of `rig run`
 * in a simulator recording), but if present it must plot.
 */
export function checkLayout(layout, seen, optional = () => false) {
  const problems = [];
  const lines = [];
  for (const { panel, path } of layout.plots) {
    const split = splitPath(path, seen.keys());
    if (split === undefined) {
      if (!optional(path)) {
        problems.push(`${panel}: ${path}: no such topic`);
      }
      lines.push(`${panel} ${path}: topic absent`);
      continue;
    }
    const { msgs } = seen.get(split.topic);
    const values = msgs.map((m) => valueAt(m, split.steps)).filter((x) => x !== undefined);
    const finite = values.filter(Number.isFinite);
    if (finite.length === 0) {
      problems.push(`${panel}: ${path}: no number in ${msgs.length} messages`);
    }
    lines.push(`${panel} ${path}: ${finite.length} of ${msgs.length} numbers`);
  }
  for (const t of layout.scene.topics) {
    const s = seen.get(t);
    if (s === undefined) {
      problems.push(`3D: ${t}: no such topic`);
    } else if (!Object.values(SCENE_SCHEMAS).includes(s.schemaName)) {
      problems.push(`3D: ${t}: schema ${s.schemaName}, which the 3D panel does not draw`);
    }
  }
  const tfs = [...seen.values()].filter((s) => s.schemaName === SCENE_SCHEMAS.tf);
  const follow = layout.scene.follow;
  const chain = tfs.flatMap((s) => s.msgs).filter((m) => m.child_frame_id === follow);
  if (follow !== undefined && chain.length === 0) {
    problems.push(`3D: no ${SCENE_SCHEMAS.tf} to the followed frame ${follow}`);
  }
  for (const m of chain) {
    const q = m.rotation;
    const n = Math.hypot(q.x, q.y, q.z, q.w);
    if (m.parent_frame_id !== "world" || !(Math.abs(n - 1) < 1e-9)) {
      problems.push(`3D: transform ${m.parent_frame_id} -> ${follow}, |q| = ${n}`);
      break;
    }
  }
  lines.push(`3D: ${layout.scene.topics.join(", ")}; ${chain.length} transforms world -> ${follow}`);
  return { problems, lines };
}
