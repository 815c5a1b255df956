// A scripted pihr user in C#, on the Unity package's runtime (clients/unity/Runtime): the console
// twin of clients/bot.py, and the package's sample "Console Client". It connects as one user, says
// hello, follows every plan exactly (to the reset point when told, then to the physical target;
// grabbed / placed / reset_done; back to its rest point with the carried offset), streams poses at
// a fixed rate along straight lines, and checks every offset the server sends against its own
// BodyWarp for the same pose (and against a second BodyWarp that is never told the plans' warp
// origin, to show what that would cost). At the end it prints one JSON line: what it sent and
// heard, and the largest |server − local| offset (m).
//
//   mcs -r:Newtonsoft.Json.dll -out:ConsoleClient.exe Runtime/*.cs Samples~/ConsoleClient/Program.cs
//   mono ConsoleClient.exe --url ws://127.0.0.1:8765/ws --user u1 --token T --moves 2
//   (--wait-done: then wait for the server's session_done, printed in the summary)
//   mono ConsoleClient.exe --parse FRAME   # a server frame, written back as this client reads it
//
// The runtime's self-checks and the sample of every message are the editor tests (Tests/Editor).
using System;
using System.Collections.Generic;
using System.Diagnostics;
using System.Globalization;
using System.Threading;
using Newtonsoft.Json.Linq;

namespace Pihr.Samples.ConsoleClient
{
    internal sealed class Options
    {
        public string Url = "ws://127.0.0.1:8765/ws";
        public string User = "u1";
        public string Token;
        public string Session;
        public double RateHz = 100.0;
        /// <summary>Hand speed along each straight line (m/s).</summary>
        public double Speed = 1.5;
        /// <summary>Intermediate poses stop this short of the goal and the last lands on it, as
        /// clients/bot.py does: a server detecting grabs and resets from the pose then sees them
        /// on the goal, where the simulator's bots do.</summary>
        public double Settle = 0.06;
        public double HandZ = 0.0;
        public int Moves = 1;
        public double Timeout = 60.0;
        /// <summary>Drop the connection (no close) once, right after the n-th new plan (0: never).</summary>
        public int DropAfterPlans = 0;
        /// <summary>After that drop the warp starts afresh (as in an app restarted mid-move): it
        /// has only what the server sends on the reconnection (welcome, state, the plan again).</summary>
        public bool RestartWarp = false;
        public bool StreamIdle = true;
        /// <summary>Say reset_done / grabbed / placed (false: leave them to the server's pose
        /// detection; the local warp then follows reset_clear, the place plan and state alone).</summary>
        public bool SendEvents = true;
        /// <summary>After its moves, wait (up to the timeout) for session_done, the other users' moves done.</summary>
        public bool WaitDone = false;
        public double Tolerance = 1e-6;
        /// <summary>wss:// only: the SHA-256 of the server's certificate to trust (what `pihr cert` printed).</summary>
        public string TlsFingerprint;

        public static Options Parse(string[] args)
        {
            var o = new Options();
            for (int i = 0; i < args.Length; i++)
            {
                string a = args[i];
                Func<string> next = () =>
                {
                    if (i + 1 >= args.Length) throw new ArgumentException(a + " needs a value");
                    return args[++i];
                };
                switch (a)
                {
                    case "--url": o.Url = next(); break;
                    case "--user": o.User = next(); break;
                    case "--token": o.Token = next(); break;
                    case "--session": o.Session = next(); break;
                    case "--rate": o.RateHz = Num(next()); break;
                    case "--speed": o.Speed = Num(next()); break;
                    case "--settle": o.Settle = Num(next()); break;
                    case "--hand-z": o.HandZ = Num(next()); break;
                    case "--moves": o.Moves = int.Parse(next(), CultureInfo.InvariantCulture); break;
                    case "--timeout": o.Timeout = Num(next()); break;
                    case "--drop-after-plans": o.DropAfterPlans = int.Parse(next(), CultureInfo.InvariantCulture); break;
                    case "--tolerance": o.Tolerance = Num(next()); break;
                    case "--no-idle-poses": o.StreamIdle = false; break;
                    case "--no-events": o.SendEvents = false; break;
                    case "--restart-warp": o.RestartWarp = true; break;
                    case "--wait-done": o.WaitDone = true; break;
                    case "--tls-fingerprint": o.TlsFingerprint = next(); break;
                    default: throw new ArgumentException("unknown option " + a);
                }
            }
            if (string.IsNullOrEmpty(o.Token)) throw new ArgumentException("--token is required");
            if (o.RateHz <= 0 || o.Speed <= 0) throw new ArgumentException("--rate and --speed must be positive");
            return o;
        }

        private static double Num(string s) { return double.Parse(s, CultureInfo.InvariantCulture); }
    }

    /// <summary>One thing to do: a pose (one per tick) or an event (right away).</summary>
    internal sealed class Step
    {
        public Vec3? Pose;
        public string Event;   // "reset_done", "grabbed", "placed", "move_done"
    }

    internal sealed class ScriptedUser
    {
        private readonly Options _o;
        private readonly Client _client;
        /// <summary>Fed like the client's warp, but with every plan stripped of its warp origin.</summary>
        private readonly BodyWarp _blind = new BodyWarp();
        private PlanMessage _lastPlan;
        private readonly Queue<Step> _steps = new Queue<Step>();
        private Vec3? _hand;        // the last pose sent
        private Vec3? _planHand;    // where the hand is once the queued steps are sent
        private Vec3? _rest;
        private Vec3 _carried = Vec3.Zero;
        private bool _resync;
        private bool _dropped, _restarted;
        private int _newPlans;

        // the offset comparison: each offset is checked once the frames that follow it are in
        // (the server answers a pose in the state the pose left: after a reset, grab or placement)
        private OffsetMessage _pending;
        private Vec3 _pendingHand;
        private int _compared;
        private double _maxDiff, _maxBlindDiff;
        private readonly JArray _mismatches = new JArray();
        private long _lastOffsetSeq = -1;

        private int _welcomes, _tasks, _plansReset, _planResends, _movesDone, _states, _sessionDones;
        private string _firstMessage;
        private readonly List<string> _errors = new List<string>();
        private readonly List<string> _disconnects = new List<string>();
        private readonly JArray _plans = new JArray();

        public ScriptedUser(Options o)
        {
            _o = o;
            _client = new Client(o.Url, o.User, o.Token, o.Session);
            _client.Connection.InitialBackoff = TimeSpan.FromSeconds(0.1);
            _client.Connection.MaxBackoff = TimeSpan.FromSeconds(2);
            _client.Connection.TlsFingerprint = o.TlsFingerprint;
            _client.MessageReceived += m => { if (_firstMessage == null) _firstMessage = m.Type; };
            _client.Welcomed += OnWelcome;
            _client.TaskReceived += t => _tasks++;
            _client.PlanReceived += OnPlan;
            _client.OffsetReceived += OnOffset;
            _client.StateReceived += OnState;
            _client.ResetCleared += () => _blind.ApplyResetClear();
            _client.ErrorReceived += e => _errors.Add(e.Code + ": " + e.Message);
            _client.SessionDone += d => _sessionDones++;
            _client.Disconnected += OnDisconnected;
        }

        public int Run()
        {
            var clock = Stopwatch.StartNew();
            double tick = 1.0 / _o.RateHz;
            double next = 0.0;
            bool timedOut = false, finished = false;
            double finishedAt = -1.0;
            _client.Start();
            while (true)
            {
                _client.Poll();
                double now = clock.Elapsed.TotalSeconds;
                if (now > _o.Timeout)
                {
                    timedOut = true;
                    break;
                }
                if (_client.Connection.Status == ConnectionStatus.Stopped)
                    break;  // a fatal error (auth, …)
                bool done = _movesDone >= _o.Moves && _steps.Count == 0;
                if (done && _o.WaitDone && _client.Done == null)
                {
                    // moves done: the others' are not yet (frames still come in below)
                }
                else if (done)
                {
                    if (finishedAt < 0) finishedAt = now;
                    // every pose answered (or a second's grace for the ones a dropped link lost)
                    if (_lastOffsetSeq >= _client.LastSeq || now - finishedAt > 1.0)
                    {
                        finished = true;
                        break;
                    }
                }
                else if (_client.Connection.Welcomed && _hand.HasValue)
                {
                    Tick();
                }
                next += tick;
                if (next < clock.Elapsed.TotalSeconds - tick)
                    next = clock.Elapsed.TotalSeconds;  // late: do not burst to catch up
                while (true)
                {
                    double left = next - clock.Elapsed.TotalSeconds;
                    if (left <= 0)
                        break;
                    if (_client.Connection.Wait(TimeSpan.FromSeconds(left)))
                        _client.Poll();  // frames in as they come, poses out on the tick
                }
            }
            _client.Stop(TimeSpan.FromSeconds(2));
            _client.Poll();
            Resolve();
            Console.WriteLine(Summary(finished, timedOut, clock.Elapsed.TotalSeconds).ToString(Newtonsoft.Json.Formatting.None));
            Console.Out.Flush();
            return finished && _mismatches.Count == 0 ? 0 : (timedOut ? 2 : 1);
        }

        // --- motion ---------------------------------------------------------------------------

        /// <summary>One tracker frame: the events at the head of the queue, then one pose.</summary>
        private void Tick()
        {
            while (_steps.Count > 0)
            {
                Step s = _steps.Dequeue();
                if (s.Pose.HasValue)
                {
                    SendPose(s.Pose.Value);
                    return;
                }
                DoEvent(s.Event);
            }
            if (_o.StreamIdle && _hand.HasValue && _movesDone < _o.Moves)
                SendPose(_hand.Value);  // a tracker keeps streaming while the hand rests
        }

        private void SendPose(Vec3 p)
        {
            if (_client.SendPose(new Vec3(p.X, p.Y, _o.HandZ)) > 0)
                _hand = p;
        }

        private void DoEvent(string e)
        {
            if (!_o.SendEvents && e != "move_done")
                return;
            switch (e)
            {
                case "reset_done": _client.SendResetDone(); _blind.ResetDone(); break;
                case "grabbed": _client.SendGrabbed(); _blind.Grabbed(); break;
                case "placed": _client.SendPlaced(); _blind.Placed(); break;
                case "move_done": _movesDone++; break;
            }
        }

        /// <summary>Poses along the straight line from where the queued steps leave the hand to
        /// <paramref name="goal"/>: one per tick at the hand's speed, stopping <c>Settle</c> short,
        /// the last one on the goal.</summary>
        private void Go(Vec3 goal)
        {
            goal = goal.XY;
            Vec3 start = _planHand.HasValue ? _planHand.Value : goal;
            double d = Vec3.DistanceXY(start, goal);
            int n = Math.Max(1, (int)(d / _o.Speed * _o.RateHz));
            for (int k = 1; k < n; k++)
            {
                Vec3 p = Vec3.Lerp(start, goal, (double)k / n);
                if (Vec3.DistanceXY(p, goal) <= _o.Settle)
                    break;
                _steps.Enqueue(new Step { Pose = p });
            }
            _steps.Enqueue(new Step { Pose = goal });
            _planHand = goal;
        }

        private void Do(string e) { _steps.Enqueue(new Step { Event = e }); }

        // --- server frames --------------------------------------------------------------------

        private void OnWelcome(WelcomeMessage w)
        {
            _welcomes++;
            Resolve();  // every frame of a lost connection is in
            if (_o.RestartWarp && _welcomes > 1 && !_restarted)
            {
                _restarted = true;  // what a restarted app has: nothing but what follows
                _client.Warp.Clear();
                _blind.Clear();
            }
            SceneUser me = _client.Me;
            if (me == null)
                throw new InvalidOperationException("the welcome's scene has no user " + _o.User);
            if (!_hand.HasValue)
                _hand = me.StartHand.XY;
            _planHand = _hand;
            _rest = me.RestPoint;
            _resync = true;
        }

        private void OnDisconnected(string why)
        {
            _disconnects.Add(why);
            _steps.Clear();   // the steps not sent are gone with the connection: plan again from the hand
            _planHand = _hand;
        }

        private void OnState(StateMessage s)
        {
            _states++;
            _blind.ApplyState(s, _o.User);
            if (!_resync)
                return;
            _resync = false;  // the first state after a (re)connection says where the server sees us
            UserStatus me;
            if (s.Users.TryGetValue(_o.User, out me) && me.Phase == "returning" && _rest.HasValue &&
                me.HandReal.HasValue && me.HandVirtual.HasValue)
            {
                _carried = (me.HandVirtual.Value - me.HandReal.Value).XY;
                Go(_rest.Value - _carried);
                Do("move_done");
            }
        }

        private void OnPlan(PlanMessage p, bool warpAgain)
        {
            // the plan under way sent again (the warp may have forgotten it: --restart-warp)
            bool again = p.SameRedirection(_lastPlan);
            _lastPlan = p;
            var blind = (PlanMessage)Protocol.Parse(p.ToJson());
            blind.WarpOriginReal = blind.WarpOriginVirtual = null;
            _blind.ApplyPlan(blind);
            var entry = new JObject { { "phase", p.Phase }, { "object", p.Object }, { "prop", p.Prop },
                                      { "reset", p.Reset }, { "again", again }, { "origin_real", p.OriginReal.ToJArray() },
                                      { "origin_virtual", p.OriginVirtual.ToJArray() } };
            if (p.WarpOriginReal.HasValue) entry["warp_origin_real"] = p.WarpOriginReal.Value.ToJArray();
            if (p.WarpOriginVirtual.HasValue) entry["warp_origin_virtual"] = p.WarpOriginVirtual.Value.ToJArray();
            _plans.Add(entry);
            if (again) _planResends++; else _newPlans++;
            if (p.Reset && !again) _plansReset++;
            // a plan sent again is carried out (again) from where the hand is
            if (p.Reset)
            {
                Go(p.ResetPoint);
                Do("reset_done");
            }
            Go(p.PhysicalTarget);
            if (p.IsPick)
            {
                Do("grabbed");
            }
            else
            {
                Do("placed");
                _carried = (p.VirtualTarget - p.PhysicalTarget).XY;
                if (_rest.HasValue)
                    Go(_rest.Value - _carried);  // the virtual hand lands on the rest point
                Do("move_done");
            }
            if (!again && _o.DropAfterPlans > 0 && _newPlans == _o.DropAfterPlans && !_dropped)
            {
                _dropped = true;
                _client.Connection.Abort();  // vanish without a close; reconnects and says hello again
            }
        }

        private void OnOffset(OffsetMessage o, Vec3? hand)
        {
            Resolve();
            _lastOffsetSeq = Math.Max(_lastOffsetSeq, o.Seq);
            if (hand.HasValue)
            {
                _pending = o;
                _pendingHand = hand.Value;
            }
        }

        private void Resolve()
        {
            if (_pending == null)
                return;
            Vec3 local = _client.Warp.Offset(_pendingHand);
            double diff = Vec3.Distance(_pending.Offset, local);
            _compared++;
            if (diff > _maxDiff) _maxDiff = diff;
            double blind = Vec3.Distance(_pending.Offset, _blind.Offset(_pendingHand));
            if (blind > _maxBlindDiff) _maxBlindDiff = blind;
            if (diff > _o.Tolerance && _mismatches.Count < 10)
                _mismatches.Add(new JObject { { "seq", _pending.Seq }, { "hand", _pendingHand.ToJArray() },
                                              { "server", _pending.Offset.ToJArray() }, { "local", local.ToJArray() },
                                              { "stage", _client.Warp.Stage.ToString() } });
            _pending = null;
        }

        private JObject Summary(bool finished, bool timedOut, double seconds)
        {
            return new JObject
            {
                { "client", "pihr-unity-cli" }, { "user", _o.User }, { "protocol", Protocol.Version },
                { "finished", finished }, { "timed_out", timedOut }, { "seconds", Math.Round(seconds, 3) },
                { "first_message", _firstMessage }, { "welcomes", _welcomes }, { "connections", _client.Connection.Connections },
                { "disconnects", new JArray(_disconnects.ToArray()) }, { "fatal", _client.Connection.FatalError },
                { "poses_sent", _client.PosesSent }, { "offsets_received", _client.OffsetsReceived },
                { "offsets_compared", _compared }, { "max_offset_diff_m", _maxDiff },
                { "max_offset_diff_without_warp_origin_m", _maxBlindDiff },
                { "mismatches", _mismatches }, { "tasks", _tasks }, { "plans_seen", _client.PlansReceived },
                { "plans_with_reset", _plansReset }, { "plans_sent_again", _planResends },
                { "reset_prompts", _client.ResetPrompts }, { "reset_clears", _client.ResetClears },
                { "states", _states }, { "moves_done", _movesDone }, { "errors", new JArray(_errors.ToArray()) },
                { "session_done", _client.Done != null ? (JToken)_client.Done.ToJObject() : JValue.CreateNull() },
                { "session_done_events", _sessionDones },
                { "plans", _plans }
            };
        }
    }

    public static class Program
    {
        public static int Main(string[] args)
        {
            try
            {
                if (args.Length == 2 && args[0] == "--parse")
                {
                    // a server frame (as the server wrote it) back out as this client reads it
                    Console.WriteLine(Protocol.Parse(args[1]).ToJson());
                    return 0;
                }
                return new ScriptedUser(Options.Parse(args)).Run();
            }
            catch (ArgumentException e)
            {
                Console.Error.WriteLine("pihr-cli: " + e.Message);
                return 64;
            }
        }
    }
}
