// A robot runtime's side of `pwmerge serve`, in Java with LCM's own Java implementation (lcm.jar)
// and the classes lcm-gen generates from formats/lcm/*.lcm: publishes routing_context_t
// messages and decodes the routing_decision_t replies, live over an LCM URL or through LCM
// event logs. Every decision is printed as one JSON line (doubles in Java's shortest
// round-trip form), so a test can compare them with `pwmerge route --json` bit for bit.
//
//   java -cp lcm.jar:pwmerge_lcm.jar:pwmerge_lcm_client.jar RoutingClient route URL CONTEXTS.safetensors OUT.jsonl [TIMEOUT_S]
//       publish every episode of a batched context file on PWMERGE_CONTEXT at URL (never the
//       default multicast provider: the URL is required, tcpq://127.0.0.1:PORT or memq://),
//       one at a time, and write the decisions that come back on PWMERGE_DECISION to OUT.jsonl
//       in episode order (a file: LCM's Java tcpq provider prints its own lines on stdout).
//   ... RoutingClient write-log LOG CONTEXTS.safetensors   the same contexts into an LCM event log
//   ... RoutingClient read-log LOG OUT.jsonl               the decisions an event log holds
//   ... RoutingClient spy-types LOG                        each channel of a log and the type
//       lcm-spy's type database finds for its messages' fingerprint (what lcm-spy would show)
//
// The context file is the one `pwmerge synth --contexts N` writes: context [E, P, d] (F32),
// mask [E, P] (U8 or BOOL), optional labels. Exit codes: 0 ok, 1 failure, 2 usage.
import java.io.IOException;
import java.io.PrintWriter;
import java.io.RandomAccessFile;
import java.nio.ByteBuffer;
import java.nio.ByteOrder;
import java.nio.charset.StandardCharsets;
import java.util.ArrayList;
import java.util.LinkedHashMap;
import java.util.List;
import java.util.Map;
import java.util.TreeMap;
import java.util.concurrent.TimeUnit;
import java.util.concurrent.locks.Condition;
import java.util.concurrent.locks.ReentrantLock;

import lcm.lcm.LCM;
import lcm.lcm.LCMDataInputStream;
import lcm.lcm.LCMSubscriber;
import lcm.logging.Log;
import pwmerge_lcm.routing_context_t;
import pwmerge_lcm.routing_decision_t;

public final class RoutingClient {
    static final String CONTEXT_CHANNEL = "PWMERGE_CONTEXT";
    static final String DECISION_CHANNEL = "PWMERGE_DECISION";

    public static void main(String[] args) {
        try {
            if ((args.length == 4 || args.length == 5) && args[0].equals("route")) {
                System.exit(route(args[1], args[2], args[3], args.length > 4 ? Double.parseDouble(args[4]) : 60.0));
            } else if (args.length == 3 && args[0].equals("write-log")) {
                writeLog(args[1], args[2]);
            } else if (args.length == 3 && args[0].equals("read-log")) {
                readLog(args[1], args[2]);
            } else if (args.length == 2 && args[0].equals("spy-types")) {
                spyTypes(args[1]);
            } else {
                System.err.println("usage: RoutingClient route URL CONTEXTS OUT [TIMEOUT_S] | write-log LOG CONTEXTS | read-log LOG OUT | spy-types LOG");
                System.exit(2);
            }
        } catch (Exception e) {
            System.err.println("RoutingClient: " + e);
            System.exit(1);
        }
    }

    // ---- routing over a live URL --------------------------------------------------------------

    static int route(String url, String contextFile, String outFile, double timeoutSeconds) throws IOException, InterruptedException {
        if (!url.startsWith("tcpq://127.0.0.1:") && !url.startsWith("memq://"))
            throw new IOException(url + ": only tcpq://127.0.0.1:PORT (or memq://) is allowed");
        List<routing_context_t> contexts = readContexts(contextFile);
        Map<Long, routing_decision_t> decisions = new TreeMap<>();
        ReentrantLock lock = new ReentrantLock();
        Condition arrived = lock.newCondition();
        LCM lcm = new LCM(url);
        lcm.subscribe(DECISION_CHANNEL, new LCMSubscriber() {
            public void messageReceived(LCM l, String channel, LCMDataInputStream in) {
                try {
                    routing_decision_t d = new routing_decision_t(in);
                    lock.lock();
                    try {
                        decisions.put(d.episode_id, d);
                        arrived.signalAll();
                    } finally {
                        lock.unlock();
                    }
                } catch (IOException e) {
                    System.err.println("RoutingClient: a decision did not decode: " + e);
                }
            }
        });
        long deadline = System.nanoTime() + (long) (timeoutSeconds * 1e9);
        for (routing_context_t c : contexts) {
            // One context in flight at a time, as a control loop sends them; sent again after a
            // second without a reply (a service that has not subscribed yet never sees the first).
            // Published outside the lock: LCM may deliver a decision while publish() runs.
            while (true) {
                long left = deadline - System.nanoTime();
                if (left <= 0) {
                    System.err.println("RoutingClient: no decision for episode " + c.episode_id + " within " + timeoutSeconds + " s");
                    lcm.close();
                    return 1;
                }
                lcm.publish(CONTEXT_CHANNEL, c);
                long wait = Math.min(left, 1_000_000_000L);
                lock.lock();
                try {
                    while (!decisions.containsKey(c.episode_id) && wait > 0) wait = arrived.awaitNanos(wait);
                    if (decisions.containsKey(c.episode_id)) break;
                } finally {
                    lock.unlock();
                }
            }
        }
        lcm.close();
        try (PrintWriter out = new PrintWriter(outFile, StandardCharsets.UTF_8)) {
            for (routing_decision_t d : decisions.values()) out.println(toJson(d));
        }
        return 0;
    }

    // ---- LCM event logs -----------------------------------------------------------------------

    static void writeLog(String logPath, String contextFile) throws IOException {
        Log log = new Log(logPath, "rw");
        long utime = 1_000_000;
        for (routing_context_t c : readContexts(contextFile)) log.write(utime++, CONTEXT_CHANNEL, c);
        log.close();
    }

    static void readLog(String logPath, String outFile) throws IOException {
        try (PrintWriter out = new PrintWriter(outFile, StandardCharsets.UTF_8)) {
            for (Log.Event e : events(logPath))
                if (e.channel.equals(DECISION_CHANNEL)) out.println(toJson(new routing_decision_t(e.data)));
        }
    }

    // lcm-spy decodes a message by the fingerprint in its first 8 bytes, looked up among the
    // LCM types on its classpath (lcm.spy.LCMTypeDatabase): the same lookup, without a display.
    static void spyTypes(String logPath) throws IOException {
        lcm.spy.LCMTypeDatabase types = new lcm.spy.LCMTypeDatabase();
        Map<String, String> seen = new TreeMap<>();
        for (Log.Event e : events(logPath)) {
            long fingerprint = ByteBuffer.wrap(e.data, 0, 8).order(ByteOrder.BIG_ENDIAN).getLong();
            Class<?> type = types.getClassByFingerprint(fingerprint);
            seen.put(e.channel, type == null ? "unknown" : type.getName());
        }
        for (Map.Entry<String, String> entry : seen.entrySet()) System.out.println(entry.getKey() + " " + entry.getValue());
    }

    static List<Log.Event> events(String logPath) throws IOException {
        List<Log.Event> out = new ArrayList<>();
        Log log = new Log(logPath, "r");
        try {
            while (true) out.add(log.readNext());
        } catch (java.io.EOFException end) {
            return out;  // the log's end
        } finally {
            log.close();
        }
    }

    // ---- the context file (safetensors) -------------------------------------------------------

    static List<routing_context_t> readContexts(String path) throws IOException {
        byte[] bytes;
        try (RandomAccessFile f = new RandomAccessFile(path, "r")) {
            if (f.length() > Integer.MAX_VALUE) throw new IOException(path + ": larger than this client reads");
            bytes = new byte[(int) f.length()];
            f.readFully(bytes);
        }
        ByteBuffer buf = ByteBuffer.wrap(bytes).order(ByteOrder.LITTLE_ENDIAN);
        long headerLength = buf.getLong(0);
        if (headerLength < 2 || headerLength > bytes.length - 8) throw new IOException(path + ": bad header length " + headerLength);
        @SuppressWarnings("unchecked")
        Map<String, Object> header = (Map<String, Object>) new Json(new String(bytes, 8, (int) headerLength, StandardCharsets.UTF_8)).value();
        int dataStart = 8 + (int) headerLength;
        Tensor context = Tensor.of(header, "context", path), mask = header.containsKey("mask") ? Tensor.of(header, "mask", path) : null;
        if (!context.dtype.equals("F32") || context.shape.length != 3) throw new IOException(path + ": context must be F32 [E, P, d]");
        int episodes = context.shape[0], tokens = context.shape[1], width = context.shape[2];
        List<routing_context_t> out = new ArrayList<>();
        for (int e = 0; e < episodes; ++e) {
            routing_context_t c = new routing_context_t();
            c.episode_id = e;
            c.num_layers = 1;
            c.layer_names = new String[] {""};  // one context shared by every scoring layer
            c.tokens = tokens;
            c.width = width;
            c.num_values = (long) tokens * width;
            c.values = new float[(int) c.num_values];
            int at = dataStart + context.begin + e * tokens * width * 4;
            for (int i = 0; i < c.values.length; ++i) c.values[i] = buf.getFloat(at + 4 * i);
            if (mask == null) {
                c.num_mask = 0;
                c.mask = new boolean[0];
            } else {
                c.num_mask = tokens;
                c.mask = new boolean[tokens];
                for (int p = 0; p < tokens; ++p) c.mask[p] = bytes[dataStart + mask.begin + e * tokens + p] != 0;
            }
            out.add(c);
        }
        return out;
    }

    static final class Tensor {
        String dtype;
        int[] shape;
        int begin;

        @SuppressWarnings("unchecked")
        static Tensor of(Map<String, Object> header, String name, String path) throws IOException {
            Object entry = header.get(name);
            if (!(entry instanceof Map)) throw new IOException(path + ": no tensor " + name);
            Map<String, Object> info = (Map<String, Object>) entry;
            Tensor t = new Tensor();
            t.dtype = (String) info.get("dtype");
            List<Object> shape = (List<Object>) info.get("shape");
            t.shape = new int[shape.size()];
            for (int i = 0; i < t.shape.length; ++i) t.shape[i] = ((Number) shape.get(i)).intValue();
            t.begin = ((Number) ((List<Object>) info.get("data_offsets")).get(0)).intValue();
            return t;
        }
    }

    // ---- JSON: the safetensors header in, one decision out ------------------------------------

    static String toJson(routing_decision_t d) {
        StringBuilder s = new StringBuilder();
        s.append("{\"episode_id\":").append(d.episode_id);
        s.append(",\"error\":").append(quote(d.error));
        s.append(",\"expert_names\":").append(strings(d.expert_names));
        s.append(",\"k\":").append(d.k);
        s.append(",\"selected\":").append(strings(d.selected));
        s.append(",\"weights\":").append(doubles(d.weights));
        s.append(",\"scores\":").append(doubles(d.scores));
        return s.append("}").toString();
    }

    static String strings(String[] values) {
        StringBuilder s = new StringBuilder("[");
        for (int i = 0; i < values.length; ++i) s.append(i == 0 ? "" : ",").append(quote(values[i]));
        return s.append("]").toString();
    }

    // Double.toString gives the shortest decimal that reads back as the same double.
    static String doubles(double[] values) {
        StringBuilder s = new StringBuilder("[");
        for (int i = 0; i < values.length; ++i) s.append(i == 0 ? "" : ",").append(Double.toString(values[i]));
        return s.append("]").toString();
    }

    static String quote(String text) {
        StringBuilder s = new StringBuilder("\"");
        for (char c : text.toCharArray()) {
            if (c == '"' || c == '\\') s.append('\\').append(c);
            else if (c < 0x20) s.append(String.format("\\u%04x", (int) c));
            else s.append(c);
        }
        return s.append('"').toString();
    }

    // The subset of JSON a safetensors header uses: objects, arrays, strings, integers.
    static final class Json {
        final String text;
        int at = 0;

        Json(String text) { this.text = text; }

        Object value() throws IOException {
            skipSpace();
            if (at >= text.length()) throw new IOException("header: unexpected end");
            char c = text.charAt(at);
            if (c == '{') {
                Map<String, Object> out = new LinkedHashMap<>();
                ++at;
                skipSpace();
                if (peek('}')) return out;
                do {
                    skipSpace();
                    String key = string();
                    skipSpace();
                    expect(':');
                    out.put(key, value());
                    skipSpace();
                } while (accept(','));
                expect('}');
                return out;
            }
            if (c == '[') {
                List<Object> out = new ArrayList<>();
                ++at;
                skipSpace();
                if (peek(']')) return out;
                do out.add(value()); while (accept(','));
                skipSpace();
                expect(']');
                return out;
            }
            if (c == '"') return string();
            int start = at;
            while (at < text.length() && "+-0123456789.eE".indexOf(text.charAt(at)) >= 0) ++at;
            if (start == at) throw new IOException("header: unexpected '" + c + "' at " + at);
            return Long.parseLong(text.substring(start, at));
        }

        String string() throws IOException {
            expect('"');
            StringBuilder s = new StringBuilder();
            while (at < text.length() && text.charAt(at) != '"') {
                char c = text.charAt(at++);
                if (c == '\\') {
                    char e = text.charAt(at++);
                    if (e == 'u') {
                        s.append((char) Integer.parseInt(text.substring(at, at + 4), 16));
                        at += 4;
                    } else s.append(e == 'n' ? '\n' : e == 't' ? '\t' : e == 'r' ? '\r' : e == 'b' ? '\b' : e == 'f' ? '\f' : e);
                } else s.append(c);
            }
            expect('"');
            return s.toString();
        }

        void skipSpace() { while (at < text.length() && Character.isWhitespace(text.charAt(at))) ++at; }
        boolean peek(char c) { if (at < text.length() && text.charAt(at) == c) { ++at; return true; } return false; }
        boolean accept(char c) { skipSpace(); return peek(c); }
        void expect(char c) throws IOException {
            skipSpace();
            if (!peek(c)) throw new IOException("header: expected '" + c + "' at " + at);
        }
    }
}
