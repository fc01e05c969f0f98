#!/usr/bin/env node
// node-opcua client for smc-runtime's OPC UA interoperability tests.
//
// Reads one JSON program on stdin, runs it, prints one JSON result on stdout (node-opcua's
// own log lines go to stderr). Exit status 0 when the program ran (operations that failed
// are reported in the result), 2 for a malformed program, 1 for anything else.
//
// Program (one client; {"clients": [program, ...]} runs several concurrently, each with its
// own connection, and prints {"clients": [result, ...]}):
//   endpoint     "opc.tcp://127.0.0.1:PORT/smc-runtime/"
//   security     {"mode": "None" | "Sign" | "SignAndEncrypt", "policy": "None" | "Basic256Sha256"}
//                (default None/None); signing needs a client certificate: "certificate" and
//                "private_key" (PEM files), else node-opcua makes a self-signed one under "pki"
//   server_certificate  the server's certificate file (DER or PEM): no endpoint lookup first
//   pki          folder of the client's certificate store (default: a new temporary folder);
//                the server's certificate is accepted without a trust list
//   user         {"name", "password"} | {"certificate", "private_key"} (X509 token) | null
//                (anonymous): the identity of the program's session
//   session      false: open no session (only "login", "open_sessions" and "sleep" then)
//   timeout      seconds per request (default 10)
//   operations   a list, run in order; each gives one entry of "results":
//     {"op": "browse", "node", "depth": 1, "references": "HierarchicalReferences"}
//         -> {"tree": {nodeId, browseName, displayName, nodeClass, typeDefinition,
//             referenceType, children: [...]}, "nodes", "references", "ms"}
//     {"op": "references", "node", "references": "References", "direction": "Forward"}
//         -> {"references": [{referenceType, isForward, nodeId, browseName, nodeClass,
//             typeDefinition}]}  (one level, every reference type by default)
//     {"op": "read", "nodes": [id, ...], "attribute": "Value"}
//         -> {"values": [{value, dataType, arrayType, status, sourceTimestamp,
//             serverTimestamp}]}  (timestamps ISO 8601 or null)
//     {"op": "write", "node", "value", "dataType": "Double", "attribute": "Value"}
//         -> {"status"}
//     {"op": "call", "object", "method", "inputs": [{"dataType", "value"}]}
//         -> {"status", "inputArgumentResults": [status], "outputs": [value]}
//     {"op": "events", "node": "i=2253", "seconds", "fields": ["EventId", "EventType",
//         "SourceName", "Message", "Severity", "Time"], "during": [operations]}
//         -> {"events": [{field: value}], "during": [results]}: subscribes, runs "during",
//            then collects until "seconds" have passed since the subscription
//     {"op": "monitor", "nodes": [id, ...], "seconds", "samplingInterval": 50,
//         "during": [operations]} -> {"changes": [{node, value, status, sourceTimestamp,
//         serverTimestamp}], "during": [results]}
//     {"op": "poll", "nodes": [id, ...], "seconds", "interval": 0.1}
//         -> {"latencies_ms": [per Read], "statuses": {status: count}, "errors": {error:
//            count}}: a well-behaved client reading the nodes every "interval" seconds
//     {"op": "session", "user": {...} | null, "operations": [...], "security", "certificate",
//         "private_key"} -> {"session", "namespaces", "results"} (or "connect"): another
//            session with that identity on a connection of its own, runs the operations,
//            closes it
//     {"op": "login", "user": {...} | null, "count": 1}
//         -> {"attempts": [{"status", "ms"}]}: on a second connection (asyncua keeps one
//            session per connection, a new one replaces the program's), "count" sessions
//            one after the other (Create + Activate), each closed again when it succeeded
//     {"op": "open_sessions", "count", "user": {...} | null, "then": "drop" | "close",
//         "stop_on_error": true} -> {"opened", "errors": {status: count}}: on a second
//            connection, "count" sessions (stopping at the first refusal unless
//            "stop_on_error" is false); "drop" then cuts that connection with its sessions
//            open (a crashed client), "close" closes them and it
//     {"op": "sleep", "seconds"} -> {}
//   Every result has "op" and "ms" (its duration); a failed operation has "error" (the
//   message) and "status" (the OPC UA status code name, when the failure carries one).
// Result: {"session": {"status", "ms"} (or {"error", "status", "ms"} when refused: no
// operations ran), "namespaces": the server's NamespaceArray, "results": [...]}, or
// {"connect": {"error", "status"}, "results": []} when no connection could be made.
// Node ids: the OPC UA string forms ("ns=2;s=tic1.PV", "i=2253") and "nsu=<uri>;s=..." (the
// namespace by URI, looked up in the server's NamespaceArray). Values: JSON numbers, strings,
// booleans; NaN and infinities as the JSON extensions NaN/Infinity/-Infinity (Python's json
// reads them; in a program, a Double or Float value may be the string "NaN", "Infinity" or
// "-Infinity"); ByteString as base64; 64-bit integers as numbers; DateTime as ISO 8601;
// NodeId as its string form ("ns=0;i=2041"); LocalizedText as {"locale", "text"};
// QualifiedName as {"namespaceIndex", "name"}; status codes by name ("BadOutOfRange").

"use strict";

// node-opcua logs warnings with console.log: keep stdout for the result.
console.log = console.info = console.warn = console.debug = console.error;

const fs = require("fs");
const os = require("os");
const path = require("path");

const opcua = require("node-opcua-client");
const {
  OPCUAClient, AttributeIds, BrowseDirection, ClientMonitoredItem, ClientSubscription, DataType,
  MessageSecurityMode, NodeClass, SecurityPolicy,
  TimestampsToReturn, UserTokenType, Variant, VariantArrayType, constructEventFilter,
  resolveNodeId,
} = opcua;
// dependencies of node-opcua-client (installed with it)
const { OPCUACertificateManager } = require("node-opcua-certificate-manager");
const { readCertificate, readPrivateKey } = require("node-opcua-crypto");

class ProgramError extends Error {}

const temporaryFolders = [];

function temporaryFolder() {
  // A certificate store for this process only, removed at exit.
  const folder = fs.mkdtempSync(path.join(os.tmpdir(), "node-opcua-pki-"));
  temporaryFolders.push(folder);
  return folder;
}

process.on("exit", () => {
  for (const folder of temporaryFolders) fs.rmSync(folder, { recursive: true, force: true });
});

const NAN = "\u0000NaN\u0000";

function plain(v) {
  // A node-opcua value as plain JSON data.
  if (v === null || v === undefined) return null;
  if (typeof v === "number") {
    if (Number.isNaN(v)) return NAN;
    if (!Number.isFinite(v)) return v > 0 ? "\u0000Infinity\u0000" : "\u0000-Infinity\u0000";
    return v;
  }
  if (typeof v === "bigint") return Number(v);
  if (typeof v === "string" || typeof v === "boolean") return v;
  if (Buffer.isBuffer(v)) return v.toString("base64");
  if (v instanceof Date) return isNaN(v.getTime()) ? null : v.toISOString();
  if (ArrayBuffer.isView(v) || Array.isArray(v)) return Array.from(v, plain);
  if (v.constructor && v.constructor.name === "NodeId") return v.toString();
  if (v.constructor && v.constructor.name === "ExpandedNodeId") return v.toString();
  if (v instanceof opcua.StatusCode) return v.name;
  if (v.constructor && v.constructor.name === "QualifiedName") return { namespaceIndex: v.namespaceIndex, name: v.name };
  if (v.constructor && v.constructor.name === "LocalizedText") return { locale: v.locale || null, text: v.text };
  if (v.constructor && v.constructor.name === "Variant") return plain(v.value);
  if (typeof v.toJSON === "function") return plain(v.toJSON());
  const out = {};
  for (const [k, x] of Object.entries(v)) {
    if (typeof x !== "function" && !k.startsWith("_")) out[k] = plain(x);
  }
  return out;
}

function int64(v) {
  // node-opcua's [high, low] pair for (U)Int64 -> a number
  return Array.isArray(v) && v.length === 2 ? v[0] * 4294967296 + v[1] : v;
}

function variantValue(variant) {
  if (!variant) return null;
  let v = variant.value;
  if (variant.dataType === DataType.Int64 || variant.dataType === DataType.UInt64) {
    v = variant.arrayType === VariantArrayType.Scalar ? int64(v) : Array.from(v || [], int64);
  }
  return plain(v);
}

function statusName(sc) {
  return sc ? sc.name : null;
}

function iso(d) {
  return d instanceof Date && !isNaN(d.getTime()) ? d.toISOString() : null;
}

function dataValue(dv) {
  return {
    value: variantValue(dv.value),
    dataType: dv.value ? DataType[dv.value.dataType] : null,
    arrayType: dv.value ? VariantArrayType[dv.value.arrayType] : null,
    status: statusName(dv.statusCode),
    sourceTimestamp: iso(dv.sourceTimestamp),
    serverTimestamp: iso(dv.serverTimestamp),
  };
}

function toVariant(spec) {
  // {"dataType": "Double", "value": 1.0} -> Variant (arrays: "arrayType": "Array")
  if (!spec || typeof spec.dataType !== "string" || !(spec.dataType in DataType)) {
    throw new ProgramError(`a value needs a "dataType" (a DataType name), got ${JSON.stringify(spec)}`);
  }
  const dataType = DataType[spec.dataType];
  const conv = (x) => {
    if ((dataType === DataType.Double || dataType === DataType.Float) && ["NaN", "Infinity", "-Infinity"].includes(x)) {
      return Number(x);
    }
    if (dataType === DataType.ByteString) return x === null ? null : Buffer.from(x, "base64");
    if (dataType === DataType.DateTime) return new Date(x);
    if (dataType === DataType.LocalizedText) return typeof x === "string" ? { text: x } : x;
    if (dataType === DataType.NodeId) return resolveNodeId(x);
    return x;
  };
  const array = spec.arrayType === "Array" || Array.isArray(spec.value);
  return new Variant({
    dataType,
    arrayType: array ? VariantArrayType.Array : VariantArrayType.Scalar,
    value: array ? spec.value.map(conv) : conv(spec.value),
  });
}

function statusOfError(err) {
  // The OPC UA status code an error carries (node-opcua puts it in the message or as a field).
  if (err && err.statusCode && err.statusCode.name) return err.statusCode.name;
  if (err && err.response && err.response.responseHeader) {
    return statusName(err.response.responseHeader.serviceResult);
  }
  const m = /\b((?:Bad|Uncertain)[A-Za-z]+)\b/.exec(String(err && err.message));
  return m ? m[1] : null;
}

function errorResult(err) {
  return { error: String(err && err.message ? err.message : err).trim().split("\n")[0], status: statusOfError(err) };
}

function identity(user) {
  if (!user) return { type: UserTokenType.Anonymous };
  if (user.name !== undefined) return { type: UserTokenType.UserName, userName: user.name, password: user.password };
  if (user.certificate) {
    return {
      type: UserTokenType.Certificate,
      certificateData: readCertificate(user.certificate),
      privateKey: readPrivateKey(user.private_key),
    };
  }
  throw new ProgramError(`user: expected {"name", "password"}, {"certificate", "private_key"} or null, got ${JSON.stringify(user)}`);
}

const CONNECTION_SECURITY_MODES = { None: MessageSecurityMode.None, Sign: MessageSecurityMode.Sign, SignAndEncrypt: MessageSecurityMode.SignAndEncrypt };

class Runner {
  constructor(program) {
    this.program = program;
    this.timeoutMs = 1000 * (program.timeout ?? 10);
    this.namespaces = null;
  }

  async connect() {
    // A new connection (secure channel) with the program's security settings.
    const p = this.program;
    const sec = p.security || {};
    const mode = CONNECTION_SECURITY_MODES[sec.mode || "None"];
    if (mode === undefined) throw new ProgramError(`security.mode: expected None, Sign or SignAndEncrypt, got ${JSON.stringify(sec.mode)}`);
    const policy = SecurityPolicy[sec.policy || (mode === MessageSecurityMode.None ? "None" : "Basic256Sha256")];
    if (policy === undefined) throw new ProgramError(`security.policy: unknown ${JSON.stringify(sec.policy)}`);
    if (!this.certificates) {
      this.pki = p.pki || temporaryFolder();
      this.certificates = new OPCUACertificateManager({ rootFolder: this.pki, automaticallyAcceptUnknownCertificate: true });
      await this.certificates.initialize();
    }
    const options = {
      applicationName: "smc-runtime-interop",
      applicationUri: p.application_uri || "urn:smc-runtime:interop-client",
      endpointMustExist: false,
      securityMode: mode,
      securityPolicy: policy,
      clientCertificateManager: this.certificates,
      connectionStrategy: { maxRetry: 0, initialDelay: 100, maxDelay: 200 },
      requestedSessionTimeout: 1000 * (p.session_timeout ?? 60),
      defaultTransactionTimeout: this.timeoutMs,
      transportTimeout: this.timeoutMs,
      keepSessionAlive: false,
    };
    if (p.certificate) {
      options.certificateFile = p.certificate;
      options.privateKeyFile = p.private_key;
    }
    if (p.server_certificate) {
      // known in advance: node-opcua then opens the secure channel as asked, without first
      // looking for an endpoint that offers this mode
      options.serverCertificate = readCertificate(p.server_certificate);
    }
    const client = OPCUAClient.create(options);
    await client.connect(p.endpoint);
    return client;
  }

  nodeId(id) {
    if (typeof id !== "string") throw new ProgramError(`a node id must be a string, got ${JSON.stringify(id)}`);
    const m = /^nsu=([^;]+);(.*)$/.exec(id);
    if (m) {
      const idx = (this.namespaces || []).indexOf(m[1]);
      if (idx < 0) throw new ProgramError(`namespace ${m[1]} is not in the server's NamespaceArray ${JSON.stringify(this.namespaces)}`);
      return resolveNodeId(`ns=${idx};${m[2]}`);
    }
    return resolveNodeId(id);
  }

  async run() {
    const p = this.program;
    const out = { results: [] };
    try {
      this.client = await this.connect();
    } catch (err) {
      if (err instanceof ProgramError) throw err;
      out.connect = errorResult(err);
      return out;
    }
    try {
      if (p.session !== false) {
        const t0 = Date.now();
        try {
          this.session = await this.client.createSession(identity(p.user));
        } catch (err) {
          if (err instanceof ProgramError) throw err;
          out.session = { ...errorResult(err), ms: Date.now() - t0 };
          return out;
        }
        out.session = { status: "Good", ms: Date.now() - t0 };
        this.namespaces = await this.session.readNamespaceArray();
        out.namespaces = this.namespaces;
      }
      out.results = await this.operations(p.operations || []);
    } finally {
      if (this.session) await this.session.close(true).catch(() => {});
      await this.client.disconnect().catch(() => {});
    }
    return out;
  }

  async operations(ops) {
    const results = [];
    for (const op of ops) {
      const fn = OPERATIONS[op.op];        // checked by checkProgram
      const t0 = Date.now();
      let r;
      try {
        if (!this.session && !["login", "open_sessions", "sleep"].includes(op.op)) {
          throw new ProgramError(`operation ${op.op} needs the program's session (session: false)`);
        }
        r = await fn.call(this, op);
      } catch (err) {
        if (err instanceof ProgramError) throw err;
        r = errorResult(err);
      }
      results.push({ op: op.op, ...r, ms: Date.now() - t0 });
    }
    return results;
  }

  async browseAll(nodeId, referenceTypeId, direction) {
    let result = await this.session.browse({
      nodeId, referenceTypeId, browseDirection: direction, includeSubtypes: true,
      nodeClassMask: 0, resultMask: 63,
    });
    if (result.statusCode.isNotGood()) {
      const e = new Error(`browse ${nodeId.toString()}: ${result.statusCode.name}`);
      e.statusCode = result.statusCode;
      throw e;
    }
    const refs = [...(result.references || [])];
    while (result.continuationPoint && result.continuationPoint.length) {
      result = await this.session.browseNext(result.continuationPoint, false);
      refs.push(...(result.references || []));
    }
    return refs;
  }
}

// names of the standard (namespace 0) types, for readable browse results
const STANDARD_NAMES = new Map();
for (const ids of [opcua.ReferenceTypeIds, opcua.ObjectTypeIds, opcua.VariableTypeIds, opcua.DataTypeIds]) {
  for (const [name, value] of Object.entries(ids || {})) STANDARD_NAMES.set(`ns=0;i=${value}`, name);
}

function typeName(nodeId) {
  // "HasComponent", "BaseDataVariableType", ... for a standard type, else its node id
  if (!nodeId || nodeId.isEmpty()) return null;
  const id = nodeId.toString();
  return STANDARD_NAMES.get(id) || id;
}

function reference(r) {
  return {
    referenceType: typeName(r.referenceTypeId),
    isForward: r.isForward,
    nodeId: r.nodeId.toString(),
    browseName: r.browseName.toString(),
    displayName: r.displayName ? r.displayName.text : null,
    nodeClass: NodeClass[r.nodeClass],
    typeDefinition: typeName(r.typeDefinition),
  };
}

function seconds(op, key = "seconds") {
  const s = op[key];
  if (typeof s !== "number" || !(s >= 0)) throw new ProgramError(`${op.op}: "${key}" must be a number of seconds >= 0, got ${JSON.stringify(s)}`);
  return s;
}

function sleep(ms) {
  return new Promise((resolve) => setTimeout(resolve, ms));
}

async function withSubscription(runner, op, monitor) {
  // Subscribe, run op.during, then wait until op.seconds after the subscription.
  const subscription = ClientSubscription.create(runner.session, {
    requestedPublishingInterval: op.publishingInterval ?? 50,
    requestedLifetimeCount: 600,
    requestedMaxKeepAliveCount: 20,
    maxNotificationsPerPublish: 0,
    publishingEnabled: true,
    priority: 1,
  });
  const failures = [];
  subscription.on("error", (err) => failures.push(String(err && err.message || err)));
  await new Promise((resolve, reject) => {
    subscription.once("started", resolve);
    subscription.once("internal_error", reject);
    subscription.once("error", reject);
  });
  const t0 = Date.now();
  const out = {};
  try {
    await monitor(subscription, out);
    out.during = await runner.operations(op.during || []);
    const left = 1000 * seconds(op) - (Date.now() - t0);
    if (left > 0) await sleep(left);
    if (failures.length) out.subscriptionErrors = failures;
  } finally {
    await subscription.terminate().catch(() => {});
  }
  return out;
}

const OPERATIONS = {
  async browse(op) {
    const referenceType = this.nodeId(op.references ? `i=${opcua.ReferenceTypeIds[op.references]}` : "i=33");
    const depth = op.depth ?? 1;
    let nodes = 1;
    let references = 0;
    const walk = async (nodeId, level) => {
      const refs = await this.browseAll(nodeId, referenceType, BrowseDirection.Forward);
      references += refs.length;
      const children = [];
      for (const r of refs) {
        nodes += 1;
        const child = reference(r);
        if (level + 1 < depth && !r.nodeId.serverIndex) {   // not on another server
          child.children = await walk(resolveNodeId(r.nodeId.toString()), level + 1);
        }
        children.push(child);
      }
      return children;
    };
    const root = this.nodeId(op.node);
    return { tree: { nodeId: root.toString(), children: await walk(root, 0) }, nodes, references };
  },

  async references(op) {
    if (op.references && !(op.references in opcua.ReferenceTypeIds)) throw new ProgramError(`references: unknown reference type ${op.references}`);
    const referenceType = resolveNodeId(`i=${opcua.ReferenceTypeIds[op.references || "References"]}`);
    const direction = BrowseDirection[op.direction || "Forward"];
    if (direction === undefined) throw new ProgramError(`references: direction must be Forward, Inverse or Both`);
    return { references: (await this.browseAll(this.nodeId(op.node), referenceType, direction)).map(reference) };
  },

  async read(op) {
    const attributeId = AttributeIds[op.attribute || "Value"];
    if (attributeId === undefined) throw new ProgramError(`read: unknown attribute ${op.attribute}`);
    if (!Array.isArray(op.nodes)) throw new ProgramError(`read: "nodes" must be a list of node ids`);
    const dvs = await this.session.read(op.nodes.map((n) => ({ nodeId: this.nodeId(n), attributeId })),
      TimestampsToReturn[op.timestamps || "Both"]);
    return { values: dvs.map(dataValue) };
  },

  async write(op) {
    const attributeId = AttributeIds[op.attribute || "Value"];
    if (attributeId === undefined) throw new ProgramError(`write: unknown attribute ${op.attribute}`);
    const status = await this.session.write({
      nodeId: this.nodeId(op.node), attributeId, value: { value: toVariant(op) },
    });
    return { status: statusName(status) };
  },

  async call(op) {
    const r = await this.session.call({
      objectId: this.nodeId(op.object), methodId: this.nodeId(op.method),
      inputArguments: (op.inputs || []).map(toVariant),
    });
    return {
      status: statusName(r.statusCode),
      inputArgumentResults: (r.inputArgumentResults || []).map(statusName),
      outputs: (r.outputArguments || []).map(variantValue),
    };
  },

  async events(op) {
    const fields = op.fields || ["EventId", "EventType", "SourceNode", "SourceName", "Time", "Message", "Severity"];
    const events = [];
    const r = await withSubscription(this, op, async (subscription) => {
      const item = ClientMonitoredItem.create(subscription,
        { nodeId: this.nodeId(op.node || "i=2253"), attributeId: AttributeIds.EventNotifier },
        { samplingInterval: 0, discardOldest: true, queueSize: 100, filter: constructEventFilter(fields) },
        TimestampsToReturn.Both);
      await new Promise((resolve, reject) => {
        item.once("initialized", resolve);
        item.once("err", (m) => reject(new Error(`event monitored item: ${m}`)));
      });
      item.on("changed", (values) => {
        const e = {};
        fields.forEach((f, i) => { e[f] = variantValue(values[i]); });
        events.push(e);
      });
    });
    return { events, ...r };
  },

  async monitor(op) {
    const changes = [];
    const r = await withSubscription(this, op, async (subscription) => {
      for (const n of op.nodes || []) {
        const item = ClientMonitoredItem.create(subscription,
          { nodeId: this.nodeId(n), attributeId: AttributeIds.Value },
          { samplingInterval: op.samplingInterval ?? 50, discardOldest: true, queueSize: 10 },
          TimestampsToReturn.Both);
        await new Promise((resolve, reject) => {
          item.once("initialized", resolve);
          item.once("err", (m) => reject(new Error(`monitored item ${n}: ${m}`)));
        });
        item.on("changed", (dv) => changes.push({ node: n, ...dataValue(dv) }));
      }
    });
    return { changes, ...r };
  },

  async poll(op) {
    // A well-behaved client: one Read of op.nodes every op.interval seconds for op.seconds.
    if (!Array.isArray(op.nodes)) throw new ProgramError(`poll: "nodes" must be a list of node ids`);
    const nodesToRead = op.nodes.map((n) => ({ nodeId: this.nodeId(n), attributeId: AttributeIds.Value }));
    const interval = 1000 * (op.interval ?? 0.1);
    const end = Date.now() + 1000 * seconds(op);
    const latencies = [];
    const statuses = {};
    const errors = {};
    while (Date.now() < end) {
      const t0 = process.hrtime.bigint();
      try {
        for (const dv of await this.session.read(nodesToRead)) {
          const name = statusName(dv.statusCode);
          statuses[name] = (statuses[name] || 0) + 1;
        }
        latencies.push(Number(process.hrtime.bigint() - t0) / 1e6);
      } catch (err) {
        const s = statusOfError(err) || errorResult(err).error;
        errors[s] = (errors[s] || 0) + 1;
      }
      const left = interval - Number(process.hrtime.bigint() - t0) / 1e6;
      if (left > 0) await sleep(left);
    }
    return { latencies_ms: latencies, statuses, errors };
  },

  async session(op) {
    // Another session, on a connection of its own, with op's identity (and security, when
    // given); runs op.operations in it and closes it.
    const program = { ...this.program, session: true, user: op.user ?? null, operations: op.operations || [] };
    for (const key of ["security", "certificate", "private_key"]) {
      if (key in op) program[key] = op[key];
    }
    const sub = new Runner(program);
    if (!("security" in op) && !("certificate" in op)) sub.certificates = this.certificates;
    return sub.run();
  },

  async login(op) {
    // asyncua keeps one session per connection: these go on a connection of their own.
    const side = await this.connect();
    const attempts = [];
    try {
      for (let i = 0; i < (op.count ?? 1); i++) {
        const t0 = Date.now();
        try {
          const s = await side.createSession(identity(op.user));
          attempts.push({ status: "Good", ms: Date.now() - t0 });
          await s.close(true).catch(() => {});
        } catch (err) {
          if (err instanceof ProgramError) throw err;
          attempts.push({ status: statusOfError(err) || errorResult(err).error, ms: Date.now() - t0 });
        }
      }
    } finally {
      await side.disconnect().catch(() => {});
    }
    return { attempts };
  },

  async open_sessions(op) {
    const then = op.then || "drop";
    if (!["drop", "close"].includes(then)) throw new ProgramError(`open_sessions: "then" must be drop or close, got ${JSON.stringify(then)}`);
    const side = await this.connect();
    const errors = {};
    const sessions = [];
    for (let i = 0; i < (op.count ?? 1); i++) {
      try {
        sessions.push(await side.createSession(identity(op.user)));
      } catch (err) {
        if (err instanceof ProgramError) throw err;
        const s = statusOfError(err) || errorResult(err).error;
        errors[s] = (errors[s] || 0) + 1;
        if (op.stop_on_error !== false) break;
      }
    }
    if (then === "drop") {
      drop(side);
    } else {
      for (const s of sessions) await s.close(true).catch(() => {});
      await side.disconnect().catch(() => {});
    }
    return { opened: sessions.length, errors };
  },

  async sleep(op) {
    await sleep(1000 * seconds(op));
    return {};
  },
};

function drop(client) {
  // Cut the TCP connection under a client: the server sees the socket close with its
  // sessions still open (as when a client crashes or is killed).
  // (node-opcua 2.182: OPCUAClientImpl._secureChannel, ClientTCP_transport._socket)
  const transport = client._secureChannel && client._secureChannel.getTransport();
  const socket = transport && transport._socket;
  if (!socket) throw new Error("drop: no socket under the client (node-opcua internals moved)");
  client.removeAllListeners();
  client.on("error", () => {});
  socket.destroy();
}

function checkProgram(program, where = "program") {
  // Catch a malformed program before any connection: exit status 2, no partial run.
  if (program === null || typeof program !== "object" || Array.isArray(program)) throw new ProgramError(`${where} must be a JSON object`);
  if (typeof program.endpoint !== "string") throw new ProgramError(`${where}: "endpoint" must be an opc.tcp:// URL`);
  const walk = (ops, at) => {
    if (!Array.isArray(ops)) throw new ProgramError(`${at} must be a list, got ${JSON.stringify(ops)}`);
    ops.forEach((op, i) => {
      if (!op || !Object.prototype.hasOwnProperty.call(OPERATIONS, op.op)) {
        throw new ProgramError(`${at}[${i}]: unknown operation ${JSON.stringify(op && op.op)} (known: ${Object.keys(OPERATIONS).join(", ")})`);
      }
      for (const key of ["during", "operations"]) {
        if (key in op) walk(op[key], `${at}[${i}].${key}`);
      }
    });
  };
  walk(program.operations || [], `${where}.operations`);
}

function finalize(result) {
  // JSON text with NaN/Infinity as the JSON extension literals Python's json reads.
  return JSON.stringify(result).replace(/"\\u0000(NaN|Infinity|-Infinity)\\u0000"/g, "$1");
}

async function main() {
  const text = fs.readFileSync(0, "utf8");
  let program;
  try {
    program = JSON.parse(text);
  } catch (err) {
    throw new ProgramError(`the program is not JSON: ${err.message}`);
  }
  let result;
  if (program && Array.isArray(program.clients)) {
    program.clients.forEach((p, i) => checkProgram(p, `clients[${i}]`));
    result = { clients: await Promise.all(program.clients.map((p) => new Runner(p).run())) };
  } else {
    checkProgram(program);
    result = await new Runner(program).run();
  }
  process.stdout.write(finalize(result) + "\n", () => process.exit(0));
}

main().catch((err) => {
  const code = err instanceof ProgramError ? 2 : 1;
  process.stderr.write(`client.js: ${err instanceof ProgramError ? "bad program: " + err.message : err.stack || err}\n`);
  process.exit(code);
});
